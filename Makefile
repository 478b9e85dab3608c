# Every target does its own set-up: a fresh machine needs nothing but `make demo` or `make test`.
PYTHON ?= $(shell command -v python3.11 || command -v python3)
VENV   ?= .venv
BIN     = $(VENV)/bin
STAMP   = $(VENV)/.installed
# LeRobot's policy code for tests/policies/lerobot lives in a venv of its own (see pyproject's
# `lerobot` extra): lerobot 0.4.4 needs --no-deps, which an extra cannot say. The `sim` extra
# (metaworld, mujoco, h5py, scipy: about 15 s, 190 MB more) runs `vls eval --policy
# lerobot:PATH` on the tabletop in tests/policies/lerobot/test_eval.py.
LR_VENV ?= .venv-lerobot
LR_STAMP = $(LR_VENV)/.installed

.PHONY: demo test lint bench clean lerobot

$(STAMP): pyproject.toml
	@# MuJoCo's offscreen renderer on machines without a GPU: OSMesa (Debian's libosmesa6)
	@ldconfig -p | grep -q libOSMesa.so || { apt-get update -qq && apt-get install -y -qq libosmesa6; } \
	  || { echo "install Debian's libosmesa6 (apt-get install libosmesa6) for rendering" >&2; exit 1; }
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet -e '.[dev]'
	touch $(STAMP)

$(LR_STAMP): pyproject.toml
	$(PYTHON) -m venv $(LR_VENV)
	$(LR_VENV)/bin/python -m pip install --quiet -e '.[lerobot,sim]'
	$(LR_VENV)/bin/python -m pip install --quiet --no-deps lerobot==0.4.4
	touch $(LR_STAMP)

lerobot: $(LR_STAMP)

demo: $(STAMP)
	$(BIN)/vls demo

test: $(STAMP) $(LR_STAMP)
	$(BIN)/ruff check src tests
	$(BIN)/python -m pytest -q
	$(LR_VENV)/bin/python -m pytest -q tests/policies/lerobot

bench: $(STAMP)
	$(BIN)/vls bench steering --json

clean:
	rm -rf $(VENV) $(LR_VENV) build src/*.egg-info .pytest_cache
