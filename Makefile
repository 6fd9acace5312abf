# The README's two commands: `make demo` and `make test`. Both create .venv when missing.
PY ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: demo test test-fast lint bench clean

$(BIN)/python:
	$(PY) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip

$(STAMP): $(BIN)/python pyproject.toml constraints.txt
	$(BIN)/python -m pip install --quiet -c constraints.txt torch==2.13.0
	$(BIN)/python -m pip install --quiet -c constraints.txt -e ".[rl,ray,dev,human]"
	touch $(STAMP)

demo: $(STAMP)
	$(BIN)/sharedenv study corrective --events 6 --out runs/demo --no-progress

test: $(STAMP)
	$(BIN)/python -m pytest -q -n 2 --dist loadgroup

test-fast: $(STAMP)
	$(BIN)/python -m pytest -q -n 2 -m "not slow"

lint: $(STAMP)
	$(BIN)/ruff check sharedenv tests benchmarks
	$(BIN)/mypy sharedenv

bench: $(STAMP)
	$(BIN)/python benchmarks/bench_plant.py
	$(BIN)/python benchmarks/bench_nmpc.py
	$(BIN)/python benchmarks/bench_arbitration.py
	$(BIN)/python benchmarks/bench_env.py

clean:
	rm -rf $(VENV) runs build dist
