# A fresh machine needs only python3 (with venv and pip), gcc and make.
PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed

.PHONY: demo test test-fast lint bench clean docs docs-quick

$(STAMP): pyproject.toml
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e '.[test]'
	touch $(STAMP)

demo: $(STAMP)
	MPLBACKEND=Agg $(BIN)/mpfc robot --out out/robot

# The tests run in parallel, one worker per core (pytest-xdist; JOBS=1 runs them in one process).
# --dist loadscope keeps each module on one worker, so that a module's shared closed loops are
# built once, and hands out the longest modules first; compiled code goes to one cache that the
# run's workers share (tests/conftest.py). --cpu-durations=N lists the N modules that cost the
# most CPU (e.g. make test PYTEST_ARGS=--cpu-durations=20); --cpu-json=FILE writes every test's and
# worker's CPU seconds (python benchmarks/suite_time.py measures the suite, the fast tier and the
# baseline tests with it).
JOBS   ?= auto
PYTEST := MPLBACKEND=Agg $(BIN)/python -m pytest -n $(JOBS) --dist loadscope $(PYTEST_ARGS)

# make test: the full suite, what CI runs (.ci/run): ruff, mypy, then every test, the import
# contract (tests/test_layers.py) and the closed loops marked slow included.
test: $(STAMP)
	$(BIN)/ruff check .
	$(BIN)/mypy
	$(PYTEST)

# make test-fast: the fast tier for development (about a minute on 2 cores): ruff, then every
# test but those marked slow (the heavy closed loops, studies, stress rows and builds).
test-fast: $(STAMP)
	$(BIN)/ruff check .
	$(PYTEST) -m "not slow"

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
