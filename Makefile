# Two entry points, both self-contained on a machine with Python 3.11 and make:
#   make demo   set up .venv and run the main job on the built-in default scenario
#   make test   set up .venv and run the test suite
PYTHON ?= $(shell command -v python3.11 || command -v python3)
VENV := .venv
STAMP := $(VENV)/.installed

.PHONY: demo test lint bench bench-ins bench-filter clean

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(VENV)/bin/python -m pip install --quiet --upgrade pip
	$(VENV)/bin/python -m pip install --quiet -e '.[dev]'
	touch $(STAMP)

demo: $(STAMP)
	$(VENV)/bin/runway-nav demo

test: $(STAMP)
	$(VENV)/bin/python -m pytest -q
	$(VENV)/bin/ruff check .

lint: $(STAMP)
	$(VENV)/bin/ruff check .

# pyins is measured against, never depended on: it lives in its own environment
BENCH_VENV := .venv-bench
$(BENCH_VENV)/.installed: pyproject.toml
	$(PYTHON) -m venv $(BENCH_VENV)
	$(BENCH_VENV)/bin/python -m pip install --quiet --upgrade pip
	$(BENCH_VENV)/bin/python -m pip install --quiet -e . python-ins smsfusion
	touch $@

bench-ins: $(BENCH_VENV)/.installed
	$(BENCH_VENV)/bin/python -m tools.bench_ins

bench-filter: $(BENCH_VENV)/.installed
	$(BENCH_VENV)/bin/python -m tools.bench_filter speed

bench: $(STAMP)
	$(VENV)/bin/python -m tools.bench_pose speed
	$(VENV)/bin/python -m tools.bench_pose accuracy

clean:
	rm -rf $(VENV) $(BENCH_VENV) build *.egg-info
