# Two commands on a fresh machine: `make up` (set up, run the system) and `make test` (set up, test).
PY ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: up test test-all setup clean

$(STAMP): pyproject.toml
	test -x $(BIN)/python || $(PY) -m venv $(VENV)
	$(BIN)/pip install -q --upgrade pip
	$(BIN)/pip install -q torch==2.13.0
	$(BIN)/pip install -q -e '.[test]'
	touch $(STAMP)

setup: $(STAMP)

up: $(STAMP)
	$(BIN)/rlnav up

test: $(STAMP)
	$(BIN)/python -m pytest -q

# The long tests too (training, soak, faults), as CI runs them.
test-all: $(STAMP)
	$(BIN)/python -m pytest -q -m ''

clean:
	rm -rf $(VENV)
