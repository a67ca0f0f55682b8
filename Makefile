# One virtual environment per checkout (.venv), made from pyproject.toml by the targets
# that need it. The package is installed NON-editable, so the tests exercise what
# `pip install .` gives a user: DBC, parameter files and scenarios found inside the
# installed package, not the source tree. Sources changing re-install it (no-deps, quick).

PYTHON ?= python3
VENV   ?= .venv
BIN    := $(VENV)/bin
DEMO   ?= demo-out
SOURCES := pyproject.toml $(shell find calib dbc plant gateway hil -type f \( -name '*.py' -o -name '*.toml' -o -name '*.dbc' \) 2>/dev/null)

.PHONY: demo test lint bench results fuzz plot-step clean venv

$(BIN)/python:
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip

$(VENV)/.deps: $(BIN)/python pyproject.toml
	$(BIN)/python -m pip install --quiet '.[dev]'
	touch $@

# numba keys a function's cached machine code on its own module's file only: a compiled
# function whose callee in another module changed would load stale code, so a reinstall
# drops the package's caches (the next run compiles, and says so), and the gateway's
# kernels compiled ahead of time (named by their sources' hash: those would only pile up).
$(VENV)/.installed: $(VENV)/.deps $(SOURCES)
	$(BIN)/python -m pip install --quiet --no-deps --force-reinstall .
	find $(VENV)/lib -path '*clutch_gateway*' \( -name '*.nbi' -o -name '*.nbc' -o -name 'clutch_kernels_*' \) -prune -exec rm -rf {} +
	touch $@

venv: $(VENV)/.installed

# The main job on the embedded default (no CAN hardware, no vcan): the rig emulator and
# the gateway together in one process on python-can's virtual bus for the 10 s 1-2
# upshift, a live table of true and estimated clutch pressures, then a candump capture,
# its E2E check, the accuracy report and the plot in $(DEMO)/. The check shows the periods
# without judging them: the demo's own summary judges its schedule (ticks skipped, with a
# warning above 1 %), and a loaded machine skipping ticks must not fail the main job.
demo: $(VENV)/.installed
	$(BIN)/clutch-gateway demo --duration 10 --out $(DEMO)
	$(BIN)/clutch-gateway check --no-period-check $(DEMO)/demo.log
	$(BIN)/clutch-plant plot-step --out $(DEMO)/step.png

test: $(VENV)/.installed
	CLUTCH_TEST_INSTALLED=1 $(BIN)/pytest

# A time-boxed fuzz run of the decode and log-reading paths (tests/gateway/test_fuzz_inputs.py):
# FUZZ_SECONDS shared among the targets; FUZZ_SEED and FUZZ_TARGET replay a finding.
FUZZ_SECONDS ?= 600
FUZZ_SEED    ?=
FUZZ_TARGET  ?=
fuzz: $(VENV)/.installed
	CLUTCH_FUZZ_SECONDS=$(FUZZ_SECONDS) CLUTCH_FUZZ_SEED=$(FUZZ_SEED) CLUTCH_FUZZ_TARGET=$(FUZZ_TARGET) \
		$(BIN)/pytest -q -s -p no:cacheprovider tests/gateway/test_fuzz_inputs.py

lint: $(VENV)/.installed
	$(BIN)/ruff check calib dbc plant gateway hil tests benchmarks
	$(BIN)/mypy

bench: $(VENV)/.installed
	$(BIN)/python benchmarks/bench_plant.py

# Every figure and table of the papers and the benchmarks, from the rig and the gateway,
# into $(RESULTS)/ (PNG and README.md) and README.md's generated block: under 20 min on 2
# idle cores. The tiny setting the test suite runs: benchmarks/results.py --quick --out DIR.
RESULTS ?= results
RESULTS_FLAGS ?=
results: $(VENV)/.installed
	$(BIN)/python benchmarks/results.py --out $(RESULTS) --readme README.md $(RESULTS_FLAGS)

plot-step: $(VENV)/.installed
	$(BIN)/clutch-plant plot-step --out $(DEMO)/step.png

clean:
	rm -rf $(VENV) $(DEMO) fuzz-out build *.egg-info .pytest_cache .mypy_cache .ruff_cache
