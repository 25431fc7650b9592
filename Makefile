# The two commands a new user needs: `make demo` and `make test`. Both install first when needed.
PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed

.PHONY: install test lint demo bench clean

$(STAMP): pyproject.toml tools/setup-system.sh $(wildcard tools/js/package-lock.json)
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -e '.[dev]'
	bash tools/setup-system.sh
	$(PY) -m services.audio2bs.jit_cache
	touch $(STAMP)

install: $(STAMP)

test: install lint
	$(PY) -m pytest -q

# The code and the layering: ruff's stated rules, and the import contracts (pyproject.toml).
lint: install
	$(VENV)/bin/ruff check .
	$(VENV)/bin/lint-imports

demo: install
	$(VENV)/bin/morpheus perform --text "Kids are sitting by the door, waiting for the rain to stop." --emotion happy --out out/demo

bench: install
	$(VENV)/bin/morpheus bench transport

clean:
	rm -rf $(VENV) out .pytest_cache
