# A fresh machine needs only python3 (with venv and pip), gcc and make.
PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed

.PHONY: demo test lint bench clean docs docs-quick

$(STAMP): pyproject.toml
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e '.[test]'
	touch $(STAMP)

demo: $(STAMP)
	MPLBACKEND=Agg $(BIN)/mpfc robot --out out/robot

test: $(STAMP)
	$(BIN)/ruff check .
	$(BIN)/mypy
	MPLBACKEND=Agg $(BIN)/python -m pytest

lint: $(STAMP)
	$(BIN)/ruff check .
	$(BIN)/mypy

bench: $(STAMP)
	$(BIN)/mpfc bench --out out/bench.json

clean:
	rm -rf $(VENV) out build src/*.egg-info .pytest_cache .ruff_cache docs/_build docs/_generated docs/api docs/auto_gallery

# The documentation site (docs/_build/html): every gallery example executed, warnings are errors.
# docs-quick executes only the gallery's quick examples (what CI and the test suite build).
docs: $(STAMP)
	MPLBACKEND=Agg $(BIN)/sphinx-build -W --keep-going -b html docs docs/_build/html

docs-quick: $(STAMP)
	MPLBACKEND=Agg MPFC_DOCS_QUICK=1 $(BIN)/sphinx-build -W --keep-going -b html docs docs/_build/html
