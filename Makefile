# The two set-up commands of the README:
#   make run    install into .venv and run the engine on the example site, simulated bus
#   make test   install into .venv and run lint, types and the whole test suite
# And for a site's host (as root, or as a user who can write PREFIX):
#   make install [PREFIX=/usr/local]   bbv in a venv of its own, PREFIX/lib/bbv, not
#                                      editable, linked as PREFIX/bin/bbv
#   make uninstall [PREFIX=/usr/local]
PYTHON ?= python3
VENV   ?= .venv
BIN     = $(VENV)/bin

PREFIX ?= /usr/local
# A venv of its own, so the site's Python packages and bbv's pins never meet; the
# symlink runs its bbv, whose shebang names the venv's python, from anywhere on PATH.
# abspath: the link must name its target from anywhere, whatever PREFIX was relative to.
INSTALL_BIN  = $(abspath $(PREFIX))/bin
INSTALL_VENV = $(abspath $(PREFIX))/lib/bbv
# What gets installed: this Makefile's checkout, wherever make runs (make -f, make -C).
SOURCE := $(patsubst %/,%,$(dir $(abspath $(lastword $(MAKEFILE_LIST)))))

.PHONY: run test lint types unit bench clean install uninstall

$(BIN)/bbv: pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/pip install --quiet --upgrade pip
	$(BIN)/pip install --quiet -e '.[dev]'
	touch $(BIN)/bbv

run: $(BIN)/bbv
	$(BIN)/bbv run --demo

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

install:
	$(PYTHON) -m venv '$(INSTALL_VENV)'
	'$(INSTALL_VENV)/bin/pip' install --quiet --upgrade '$(SOURCE)'
	mkdir -p '$(INSTALL_BIN)'
	ln -sfn '$(INSTALL_VENV)/bin/bbv' '$(INSTALL_BIN)/bbv'
	'$(INSTALL_BIN)/bbv' --version

uninstall:
	rm -f '$(INSTALL_BIN)/bbv'
	rm -rf '$(INSTALL_VENV)'

clean:
	rm -rf $(VENV) .mypy_cache .pytest_cache .ruff_cache .hypothesis
