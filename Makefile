# One-command setup: `make demo` runs the main job, `make test` runs the test suite.
# Both create .venv on first use. TORCH pins the CPU build that this project is tested with.
PYTHON ?= python3
VENV   ?= .venv
PY     := $(VENV)/bin/python
TORCH  ?= torch==2.13.0

.PHONY: setup test lint demo demo-headless bench clean

$(VENV)/.installed: pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q "$(TORCH)"
	$(PY) -m pip install -q -e '.[all,dev]'
	touch $@

setup: $(VENV)/.installed

test: setup
	$(PY) -m pytest -q

lint: setup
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
	rm -rf $(VENV) .pytest_cache .mypy_cache .ruff_cache demo-out
