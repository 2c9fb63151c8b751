# Two commands do everything on a fresh machine with Python >= 3.11 and make:
#   make demo   set up .venv, install graphloc, run the main job on shipped data
#   make test   set up .venv, install graphloc with its dev tools, run the tests
PYTHON ?= python3
VENV   ?= .venv
BIN    := $(VENV)/bin

.PHONY: demo test lint bench clean

$(BIN)/graphloc: pyproject.toml
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e '.[dev]'
	touch $@

demo: $(BIN)/graphloc
	$(BIN)/graphloc demo -o demo-output

test: $(BIN)/graphloc
	$(BIN)/python -m pytest -q

lint: $(BIN)/graphloc
	$(BIN)/ruff check .

bench: $(BIN)/graphloc
	for b in benchmarks/bench_*.py; do $(BIN)/python $$b || exit 1; done

clean:
	rm -rf $(VENV) demo-output .pytest_cache
