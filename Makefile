# Set-up and the two main jobs. `make demo` and `make test` work on a fresh machine
# that has only Python (>= 3.11), pip and make: they create .venv and install into it.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: demo test bench clean

$(BIN)/python:
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip

$(STAMP): pyproject.toml | $(BIN)/python
	$(BIN)/python -m pip install --quiet -e '.[test]'
	$(BIN)/python -c 'from fcs.allocation.wls import warm_up; print("WLS solver kernel:", warm_up())'
	touch $(STAMP)

demo: $(STAMP)
	$(BIN)/python -m ground.sim compare acm1 --out out

test: $(STAMP)
	$(BIN)/python -m pytest -q

bench: $(STAMP)
	$(BIN)/python tools/bench_allocation.py

clean:
	rm -rf $(VENV) out .pytest_cache
