# Quick start: `make demo` and `make test`; both create .venv when it is missing.
# `make docs` builds the site into site/ (warnings are errors); `make dist` the sdist and wheel.
PYTHON ?= python3
VENV   := .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.installed
DEMO   ?= occlusion_demo

.PHONY: demo test docs dist lint bench clean

$(STAMP): pyproject.toml
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -e '.[dev]'
	touch $(STAMP)

demo: $(STAMP)
	$(VENV)/bin/uvsopt run $(DEMO) --out runs/$(DEMO) --summary

# The test suite builds the site (tests/test_docs_site.py) and the wheel
# (tests/test_packaging.py) itself; it runs on every core (pytest-xdist), each test in one
# worker process.
test: $(STAMP)
	$(VENV)/bin/ruff check uvsopt tests benchmarks docs/examples
	$(VENV)/bin/lint-imports
	$(PY) -m pytest -q -n auto

# Never -q: it hides the warnings that --strict turns into errors.
docs: $(STAMP)
	$(VENV)/bin/mkdocs build --strict

dist: $(STAMP)
	rm -rf dist
	$(PY) -m build --no-isolation --outdir dist .
	$(VENV)/bin/twine check --strict dist/*

bench: $(STAMP)
	$(VENV)/bin/uvsopt bench

clean:
	rm -rf runs site dist build .pytest_cache .ruff_cache .mypy_cache
