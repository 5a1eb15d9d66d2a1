# Every target creates or reuses .venv and installs the project from pyproject.toml.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
OUT ?= demo-output

.PHONY: demo test test-all fuzz lint format bench mutation mutation-sample clean

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e ".[io,report,dask,bench,dev]"
	touch $(STAMP)

demo: $(STAMP)
	$(BIN)/forcestate demo --out $(OUT)

test: $(STAMP)
	$(BIN)/python -m pytest -q

test-all: $(STAMP)
	$(BIN)/python -m pytest -q -m ""

fuzz: $(STAMP)  # make test with new random examples in the property tests (make test's are fixed)
	HYPOTHESIS_PROFILE=explore $(BIN)/python -m pytest -q

lint: $(STAMP)
	$(BIN)/ruff check src tests benchmarks
	$(BIN)/ruff format --check src tests benchmarks

format: $(STAMP)
	$(BIN)/ruff format src tests benchmarks
	$(BIN)/ruff check --fix src tests benchmarks

# mutation score of the core (terms, forcemap, fit/linear, fit/uncertainty, the readers):
# see [tool.mutmut] in pyproject.toml; one worker, niced (about an hour on 2 cores)
mutation: $(STAMP)
	rm -rf mutants
	nice -n 15 $(BIN)/mutmut run --max-children 1 || true
	$(BIN)/python tests/mutation_score.py

# the same on a seeded 12 % sample of every module's mutants (about 30 min on 2 shared cores):
# a first run with a pattern that matches nothing generates the mutants, then the sample runs
mutation-sample: $(STAMP)
	rm -rf mutants
	$(BIN)/mutmut run --max-children 1 no-such-mutant >/dev/null 2>&1 || true
	nice -n 15 $(BIN)/mutmut run --max-children 1 $$($(BIN)/python tests/mutation_sample.py) || true
	$(BIN)/python tests/mutation_score.py

bench: $(STAMP)
	$(BIN)/python benchmarks/run_all.py

clean:
	rm -rf $(VENV) $(OUT) build src/*.egg-info mutants
