# Quick start: `make demo` and `make test`; both create .venv when it is missing.
PYTHON ?= python3
VENV   := .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.installed
DEMO   ?= occlusion_demo

.PHONY: demo test lint bench clean

$(STAMP): pyproject.toml
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -e '.[dev]'
	touch $(STAMP)

demo: $(STAMP)
	$(VENV)/bin/uvsopt run $(DEMO) --out runs/$(DEMO) --summary

test: $(STAMP)
	$(VENV)/bin/ruff check uvsopt tests benchmarks
	$(VENV)/bin/lint-imports
	$(PY) -m pytest -q

bench: $(STAMP)
	$(VENV)/bin/uvsopt bench

clean:
	rm -rf runs .pytest_cache .ruff_cache .mypy_cache
