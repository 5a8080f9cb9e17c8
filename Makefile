# Two commands for a newcomer: `make demo` (set up, run Table 1 scenario 4, print a summary
# and write figures) and `make test` (set up, run the whole suite). Everything lives in .venv.
PYTHON ?= python3
VENV   ?= .venv
BIN     = $(VENV)/bin

.PHONY: setup test lint demo clean

setup: $(VENV)/.installed

$(VENV)/.installed: pyproject.toml setup.py
	$(PYTHON) -m venv $(VENV)
	$(BIN)/pip install -q --upgrade pip
	$(BIN)/pip install -q -e '.[test]'
	touch $@

test: setup
	$(BIN)/python -m pytest

# the linter over the tree, the type checker over the modules pyproject.toml lists ([tool.mypy] files)
lint: setup
	$(BIN)/ruff check .
	$(BIN)/mypy

demo: setup
	$(BIN)/mmpc scenarios --only 4 --out runs/demo

clean:
	rm -rf $(VENV) runs .pytest_cache
