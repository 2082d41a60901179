# The two newcomer commands (see README): `make demo` and `make test`.
PY ?= python3
VENV := .venv
BIN := $(VENV)/bin

.PHONY: setup demo test bench clean

$(BIN)/python:
	$(PY) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip

setup: $(BIN)/python
	$(BIN)/python -m pip install --quiet -e '.[dev]'

demo: setup
	$(BIN)/python -m collector.demo

test: setup
	$(BIN)/ruff check agent collector shared tests
	$(BIN)/python -m pytest -q

bench: setup
	$(BIN)/loader-agent bench

clean:
	rm -rf $(VENV) build *.egg-info demo
	find agent -name '_*.so' -delete    # the compiled cores built in place
