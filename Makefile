# Two commands do all the set-up on a fresh machine with Python >= 3.10, make and a C++17
# compiler (Debian/Ubuntu/Raspberry Pi OS: sudo apt-get install g++):
#   make run   - the main job: the daemon on the simulated ODIN in real time (Ctrl-C stops it)
#   make test  - lint and the whole test suite
PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed-stamp
# [build-system].requires of pyproject.toml (tests/test_build.py keeps them equal): installed
# into the venv so that the editable install builds without isolation and can rebuild the
# compiled core (cpp/) in build/ when it changes
BUILD_REQUIRES := "scikit-build-core>=0.11,<2" "nanobind>=2.9,<4" "libpinocchio>=4.1,<4.2" \
                  "cmeel-eigen>=3.4,<3.5"

.PHONY: run test lint bench mutate mutate-cpp clean

$(STAMP): pyproject.toml CMakeLists.txt $(wildcard cpp/*.cpp cpp/*.hpp)
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet $(BUILD_REQUIRES)
	command -v cmake >/dev/null || $(BIN)/python -m pip install --quiet "cmake>=3.18,<5"
	command -v ninja >/dev/null || $(BIN)/python -m pip install --quiet "ninja>=1.10"
	$(BIN)/python -m pip install --quiet --no-build-isolation -e '.[test]'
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
	$(BIN)/uvmsd bench closed-loop --readme docs/closed-loop.md

# mutation testing (docs/mutation.md): long (hours on 2 cores), resumable, not part of `test`;
# MUTANTS="uvmsd.control.laws.*" limits it to some mutants
mutate: $(STAMP)
	nice -n 10 $(BIN)/mutmut run --max-children 2 $(MUTANTS)
	$(BIN)/mutmut results --all true | $(BIN)/python tests/mutation_score.py --survivors

# hand-made mutants of the compiled core (cpp/, which mutmut cannot mutate): ~35 min on 2 cores;
# MUTANTS="L5 C4" runs some (tests/cpp_mutants.py)
mutate-cpp: $(STAMP)
	nice -n 10 $(BIN)/python tests/cpp_mutants.py $(MUTANTS)

clean:
	rm -rf $(VENV) build *.egg-info mutants
