# Two entry points for a newcomer: `make demo` (the appliance on the simulated rig) and `make test`.
PYTHON ?= python3
VENV   ?= .venv
BIN    := $(VENV)/bin
OUT    ?= demo-out

.PHONY: setup demo test lint bench clean

$(BIN)/smartflash: pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/pip install -q --upgrade pip
	$(BIN)/pip install -q -e '.[dev]'
	$(BIN)/python -m compileall -q smartflash  # as pip does for a wheel: no first-run compile
	touch $@

setup: $(BIN)/smartflash

# Calibrate -> capture -> solve -> export on the simulated rig; prints where everything went.
demo: setup
	rm -rf $(OUT)
	$(BIN)/smartflash run --simulate --script demo --out $(OUT)

test: setup
	$(BIN)/ruff check .
	$(BIN)/python -m pytest

bench: setup
	for b in bench/*.py; do $(BIN)/python $$b || exit 1; done

clean:
	rm -rf $(VENV) $(OUT) .pytest_cache
