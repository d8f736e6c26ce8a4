# Two commands on a fresh machine with Python >= 3.11 and make:
#   make demo   - creates .venv, installs safe-handover, runs the handover demo
#   make test   - creates .venv, installs safe-handover[test], runs the test suite
PYTHON ?= python3
VENV   ?= .venv
BIN    := $(VENV)/bin
DEMO_ARGS ?=

.PHONY: demo test install install-test bench reliability clean

$(BIN)/python:
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip

$(VENV)/.installed: $(BIN)/python pyproject.toml
	$(BIN)/python -m pip install --quiet -e '.[test]'
	touch $@

install: $(VENV)/.installed

demo: install
	$(BIN)/handover demo $(DEMO_ARGS)

test: install
	$(BIN)/python -m pytest -q

bench: install
	for b in distance control stream kinova loop adapt; do $(BIN)/handover bench $$b --json; done

clean:
	rm -rf $(VENV) build *.egg-info handover-demo
