# One-command setup: `make demo` runs the main job, `make test` runs the test suite.
# Both create .venv on first use. TORCH pins the CPU build that this project is tested with.
PYTHON ?= python3
VENV   ?= .venv
PY     := $(VENV)/bin/python
TORCH  ?= torch==2.13.0
FLOORS := rl runtime console hub launch examples fleet coordinator

.PHONY: setup test test-tools test-pythons lint typecheck-tree demo demo-headless bench clean

$(VENV)/.installed: pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q "$(TORCH)"
	$(PY) -m pip install -q -e '.[all,dev]'
	$(PY) -c 'from gridcourier.fleet import sipp_jit; sipp_jit.warm()'  # compiled once, kept by numba
	touch $@

setup: $(VENV)/.installed

# The suite drives mosquitto, tmux, openssl, systemd-analyze, zsh, fish and chromium for real. Without root to install
# them, stop before anything else with one line naming what is missing (never half a suite).
test-tools:
	$(if $(shell sh scripts/test-tools.sh --check),$(error $(shell sh scripts/test-tools.sh --check)))
	@sh scripts/test-tools.sh

# One pytest worker a core (TEST_JOBS=0: one process); a file's tests stay on one worker.
TEST_JOBS ?= auto
test: test-tools setup
	$(PY) -m pytest -q -n $(TEST_JOBS) --dist loadfile

# mypy checks the installed layout: each floor under its package name, as the wheel has it.
typecheck-tree:
	@rm -rf .typecheck && mkdir -p .typecheck/gridcourier
	@for f in gridcourier/*; do ln -s "../../$$f" .typecheck/gridcourier/; done
	@for d in $(FLOORS); do ln -s "../../$$d" ".typecheck/gridcourier/$$d"; done

lint: setup typecheck-tree
	$(VENV)/bin/ruff check .
	$(VENV)/bin/mypy

# The console with an embedded MQTT broker, the blob server and a simulated robot.
demo: setup
	$(VENV)/bin/gridcourier demo examples/warehouse.txt

# The same loop without a screen: train, publish, wait for the robot to arrive; one JSON line.
demo-headless: setup
	$(VENV)/bin/gridcourier demo examples/warehouse.txt --headless

bench: setup
	$(PY) bench/run_all.py

clean:
	rm -rf $(VENV) .pytest_cache .mypy_cache .ruff_cache .typecheck demo-out build dist

# The robot side (runtime, wire contract, backends against their emulated daemons) on each Python a
# Pi may have: 3.11, 3.12 and 3.13 (pyenv's, when installed), each in a venv of its own.
PI_PYTHONS ?= 3.11 3.12 3.13
PI_TESTS   := tests/test_backends.py tests/test_jobs.py tests/test_protocol.py tests/test_decoder.py \
              tests/test_pid.py tests/test_estop_button.py tests/test_calibrate.py
test-pythons:
	@for v in $(PI_PYTHONS); do \
	  py=$$(ls -d $$HOME/.pyenv/versions/$$v*/bin/python 2>/dev/null | head -1); \
	  [ -n "$$py" ] || py=$$(command -v python$$v); \
	  if [ -z "$$py" ] || ! $$py -c "" 2>/dev/null; then echo "python$$v: not installed, skipped"; continue; fi; \
	  $$py -m venv .venv-$$v && .venv-$$v/bin/pip install -q -e . pytest pytest-asyncio pytest-timeout hypothesis \
	    && .venv-$$v/bin/python -m pytest -q -p no:cacheprovider $(PI_TESTS) || exit 1; \
	done
