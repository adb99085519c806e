# Set-up and the two main jobs. `make demo` and `make test` work on a fresh machine
# that has only Python (>= 3.11), pip and make: they create .venv and install into it.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: demo test bench clean kernels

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
# start: a cold numba cache costs the first FCS about 12 s of CPU (much more wall time on a loaded machine).
# The packages' bytecode is written here too: where PYTHONDONTWRITEBYTECODE is set, Python never writes it, and every
# process would compile its sources again at start-up (about 0.04 s of CPU per process; docs/decisions.md).
kernels: $(STAMP)
	$(BIN)/python -m compileall -q fcs sitl ground tools
	$(BIN)/python -c 'from fcs.allocation.wls import warm_up; print("WLS solver kernel:", warm_up())'
	$(BIN)/python -c 'from fcs.allocation.kernels import warm_up; print("allocation kernels:", warm_up())'
	$(BIN)/python -c 'from sitl.rigid_body import warm_up; print("plant RK4 kernel:", warm_up())'
	$(BIN)/python -c 'from sitl.step_kernel import warm_up; print("plant period kernel:", warm_up())'

demo: kernels
	$(BIN)/python -m ground.sim compare acm1 --out out

# Two workers (the machine this is built for has 2 cores); one test file per worker at a time, so a flight
# shared by a file's tests through a session- or module-scoped fixture is flown once (docs/decisions.md). Flights
# paced by the wall clock run afterwards, alone, so the other worker's load does not eat their 10 ms ticks.
test: kernels
	$(BIN)/python -m pytest -q -n 2 --dist loadfile -m "not realtime"
	$(BIN)/python -m pytest -q -m realtime

bench: $(STAMP)
	$(BIN)/python tools/bench_allocation.py

clean:
	rm -rf $(VENV) out .pytest_cache
