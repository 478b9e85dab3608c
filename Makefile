# Every target does its own set-up: a fresh machine needs nothing but `make demo` or `make test`.
PYTHON ?= $(shell command -v python3.11 || command -v python3)
VENV   ?= .venv
BIN     = $(VENV)/bin
STAMP   = $(VENV)/.installed
# LeRobot for tests/policies/lerobot lives in a venv of its own: lerobot 0.7.1 (its current
# release) needs Python >= 3.12 and numpy 2, and brings its own torch (2.14, from PyPI a CUDA
# build: about 5.8 GB in the venv, 75 s to install on these machines). It is installed first, the
# ordinary way, and vls after it: vls's torch range then keeps LeRobot's torch. The `sim` extra
# runs `vls eval --policy lerobot:PATH` on the tabletop (tests/policies/lerobot/test_eval.py), and
# `grounding` its steered methods from the RGB-D views (`--keypoints grounding`).
LR_VENV ?= .venv-lerobot
LR_STAMP = $(LR_VENV)/.installed
LR_PYTHON ?= $(shell for p in python3.12 $$(ls -d $$HOME/.pyenv/versions/3.12*/bin/python3.12 \
  2>/dev/null); do $$p -c '' 2>/dev/null && { command -v $$p; } && break; done)

.PHONY: demo test lint bench clean lerobot

$(STAMP): pyproject.toml
	@# MuJoCo's offscreen renderer on machines without a GPU: OSMesa (Debian's libosmesa6)
	@ldconfig -p | grep -q libOSMesa.so || { apt-get update -qq && apt-get install -y -qq libosmesa6; } \
	  || { echo "install Debian's libosmesa6 (apt-get install libosmesa6) for rendering" >&2; exit 1; }
	$(PYTHON) -m venv $(VENV)
	@# the CPU wheel of torch that lies on these machines' disk; pyproject's range then keeps it
	$(BIN)/python -m pip install --quiet torch==2.13.0
	$(BIN)/python -m pip install --quiet -e '.[dev]'
	touch $(STAMP)

$(LR_STAMP): pyproject.toml
	@test -n "$(LR_PYTHON)" || { echo "make lerobot needs Python 3.12 (lerobot 0.7 requires it):" \
	  "install it, or name it: make LR_PYTHON=/path/to/python3.12" >&2; exit 1; }
	rm -rf $(LR_VENV)
	$(LR_PYTHON) -m venv $(LR_VENV)
	$(LR_VENV)/bin/python -m pip install --quiet 'lerobot[diffusion,smolvla,pi,dataset,training]==0.7.1'
	$(LR_VENV)/bin/python -m pip install --quiet -e '.[lerobot,sim,grounding]'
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
