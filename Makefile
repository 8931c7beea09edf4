# One-command setup: `make demo` runs the main job, `make test` runs the test suite.
# Both create .venv on first use. TORCH pins the CPU build that this project is tested with.
PYTHON ?= python3
VENV   ?= .venv
PY     := $(VENV)/bin/python
TORCH  ?= torch==2.13.0

.PHONY: setup test lint demo bench clean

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

# Until `gridcourier demo` (console + broker + blob server + runtime) exists, the demo runs the
# pipeline from the command line: make a course, train both learners, draw the path, drive it.
demo: setup
	@mkdir -p demo-out
	$(VENV)/bin/gridcourier course show examples/warehouse.txt
	$(VENV)/bin/gridcourier train examples/warehouse.txt --algo q --out demo-out/plan-q.json --json
	$(VENV)/bin/gridcourier train examples/warehouse.txt --algo dqn --out demo-out/plan-dqn.json --json
	$(VENV)/bin/gridcourier course show examples/warehouse.txt demo-out/plan-q.json
	$(VENV)/bin/gridcourier decode demo-out/plan-q.json
	$(VENV)/bin/gridcourier drive demo-out/plan-q.json --json

bench: setup
	$(PY) bench/run_all.py

clean:
	rm -rf $(VENV) .pytest_cache .mypy_cache .ruff_cache demo-out
