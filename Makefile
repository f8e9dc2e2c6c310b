# Two commands do all the set-up on a fresh machine with Python >= 3.10 and make:
#   make run   - the main job: the daemon on the simulated ODIN in real time (Ctrl-C stops it)
#   make test  - lint and the whole test suite
PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed-stamp

.PHONY: run test lint bench mutate clean

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e '.[test]'
	touch $(STAMP)

run: $(STAMP)
	$(BIN)/uvmsd run --mission demo

lint: $(STAMP)
	$(BIN)/ruff check uvmsd drivers sim tests

test: lint
	$(BIN)/python -m pytest -q

bench: $(STAMP)
	$(BIN)/uvmsd bench model
	$(BIN)/uvmsd bench loop --seconds 60
	$(BIN)/uvmsd bench telemetry
	$(BIN)/uvmsd bench hil
	$(BIN)/uvmsd bench closed-loop --readme README.md

# mutation testing (docs/mutation.md): long (hours on 2 cores), resumable, not part of `test`;
# MUTANTS="uvmsd.control.laws.*" limits it to some mutants
mutate: $(STAMP)
	nice -n 10 $(BIN)/mutmut run --max-children 2 $(MUTANTS)
	$(BIN)/mutmut results --all true | $(BIN)/python tests/mutation_score.py --survivors

clean:
	rm -rf $(VENV) build *.egg-info mutants
