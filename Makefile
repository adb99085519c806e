# Set-up and the two main jobs. `make demo` and `make test` work on a fresh machine
# that has only Python (>= 3.11), pip and make: they create .venv and install into it.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: demo test bench clean kernels
# Plain `make`: everything installed into .venv, the bytecode written, the kernels loaded.
.DEFAULT_GOAL := kernels

$(BIN)/python:
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip

$(STAMP): pyproject.toml | $(BIN)/python
	$(BIN)/python -m pip install --quiet -e '.[test]'
	# MAVProxy for tests/e2e/test_mavproxy.py, without its GUI dependencies (opencv, vtk); the test extra has
	# the three it needs (pyserial, defusedxml, pynmeagps)
	$(BIN)/python -m pip install --quiet --no-deps mavproxy==1.8.75
	touch $(STAMP)

# The compiled kernels are loaded (compiled, when a source changed since the last build) before the processes
# start: a cold numba cache costs the first FCS many seconds of CPU (docs/performance.md, "Start-up").
# The packages' bytecode is written here too: where PYTHONDONTWRITEBYTECODE is set, Python never writes it, and every
# process would compile its sources again at start-up (docs/decisions/build.md BLD-2). What is loaded is the warm
# start server's list (ground/launch.py WARM_PRELOAD), so a kernel is named in one place.
kernels: $(STAMP)
	$(BIN)/python -m compileall -q plumbing fcs sitl ground tools
	$(BIN)/python -c 'import importlib; from ground.launch import WARM_PRELOAD; \
		[print(f"{name}:", getattr(importlib.import_module(name.partition(":")[0]), name.partition(":")[2])()) \
		 for name in WARM_PRELOAD if ":" in name]'

# `make demo INSTANCES=40-49` keeps the demo's runs inside those instance numbers (their ports).
demo: kernels
	$(BIN)/python -m ground.sim compare acm1 --out out $(if $(INSTANCES),--instances $(INSTANCES))

# Two workers (the machine this is built for has 2 cores), fed work units longest first: the tests that share a
# flight (a module- or session-scoped fixture) are one unit, so it is flown once; every other test is a unit of
# its own (tests/conftest.py, docs/decisions/build.md BLD-3). Flights paced by the wall clock run afterwards, two at a time,
# without the lockstep flights beside them. The test modules' bytecode is written as well (the packages' by
# `kernels`): where PYTHONDONTWRITEBYTECODE is set, each pytest process rewrote the asserts of every test module
# again (docs/decisions/build.md BLD-4).
PYTEST := env -u PYTHONDONTWRITEBYTECODE $(BIN)/python -m pytest -q -n 2 --dist loadgroup --no-loadscope-reorder
test: kernels
	$(PYTEST) -m "not realtime"
	$(PYTEST) -m realtime

bench: $(STAMP)
	$(BIN)/python tools/bench_allocation.py

clean:
	rm -rf $(VENV) out .pytest_cache
