# Every target does its own set-up: a fresh machine needs nothing but `make demo` or `make test`.
PYTHON ?= $(shell command -v python3.11 || command -v python3)
VENV   ?= .venv
BIN     = $(VENV)/bin
STAMP   = $(VENV)/.installed

.PHONY: demo test lint bench clean

$(STAMP): pyproject.toml
	@# MuJoCo's offscreen renderer on machines without a GPU: OSMesa (Debian's libosmesa6)
	@ldconfig -p | grep -q libOSMesa.so || { apt-get update -qq && apt-get install -y -qq libosmesa6; } \
	  || { echo "install Debian's libosmesa6 (apt-get install libosmesa6) for rendering" >&2; exit 1; }
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet -e '.[dev]'
	touch $(STAMP)

demo: $(STAMP)
	$(BIN)/vls demo

test: $(STAMP)
	$(BIN)/ruff check src tests
	$(BIN)/python -m pytest -q

bench: $(STAMP)
	$(BIN)/vls bench steering --json

clean:
	rm -rf $(VENV) build src/*.egg-info .pytest_cache
