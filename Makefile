# The two set-up commands of the README:
#   make run    install into .venv and run the engine on the example site, simulated bus
#   make test   install into .venv and run lint, types and the whole test suite
PYTHON ?= python3
VENV   ?= .venv
BIN     = $(VENV)/bin

.PHONY: run test lint types unit bench clean

$(BIN)/bbv: pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/pip install --quiet --upgrade pip
	$(BIN)/pip install --quiet -e '.[dev]'
	touch $(BIN)/bbv

run: $(BIN)/bbv
	$(BIN)/bbv run

test: $(BIN)/bbv lint types unit

lint: $(BIN)/bbv
	$(BIN)/ruff check scheduler tests bench migrations
	$(BIN)/ruff format --check scheduler tests bench migrations

types: $(BIN)/bbv
	$(BIN)/mypy

unit: $(BIN)/bbv
	$(BIN)/pytest -q

bench: $(BIN)/bbv
	$(BIN)/python bench/bus.py
	$(BIN)/python bench/compile.py
	$(BIN)/python bench/soak.py

clean:
	rm -rf $(VENV) .mypy_cache .pytest_cache .ruff_cache .hypothesis
