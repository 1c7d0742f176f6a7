# The README's first two commands: `make demo` and `make test`. Each sets up what it needs.
PYTHON ?= python3
VENV   ?= .venv
BIN     = $(VENV)/bin
# PoCL's compiled-kernel cache, inside the checkout so that CI's runs reuse it.
export POCL_CACHE_DIR ?= $(CURDIR)/.cache/pocl

.PHONY: demo test setup bench clean

$(BIN)/.installed: pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install -q --upgrade pip
	$(BIN)/python -m pip install -q -e '.[test]'
	touch $@

setup: $(BIN)/.installed

demo: setup
	$(BIN)/clsway simulate scenes/forest.toml -o out/forest_cache

test: setup
	$(BIN)/python -m pytest -q

clean:
	rm -rf $(VENV) out .cache .pytest_cache
