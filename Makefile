# The two set-up commands of the README:
#   make demo   install into .venv and run the main job on a simulated bus
#   make test   install into .venv and run lint, types and the whole test suite
PYTHON ?= python3
VENV   ?= .venv
BIN     = $(VENV)/bin

.PHONY: demo test lint types unit bench clean

$(BIN)/bbv: pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/pip install --quiet --upgrade pip
	$(BIN)/pip install --quiet -e '.[dev]'
	touch $(BIN)/bbv

demo: $(BIN)/bbv
	$(BIN)/bbv demo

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

clean:
	rm -rf $(VENV) .mypy_cache .pytest_cache .ruff_cache .hypothesis
