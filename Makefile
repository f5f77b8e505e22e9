# Set-up and checks from a fresh clone: `make test`, `make demo`. Both create or reuse .venv.
SHELL := /bin/bash
PYTHON ?= $(shell command -v python3.11 || command -v python3)
VENV := .venv
STAMP := $(VENV)/.requirements-installed
# The package itself, editable (the tree's code is what runs): labcl_eval, labcl_train, ... in .venv/bin.
INSTALLED := $(VENV)/.labcl_ros-installed
PY := $(VENV)/bin/python
PYTEST_ARGS ?=

# One BLAS/OpenMP thread per process unless the caller says otherwise: the tests start several
# processes (colcon, DDS peers) and oversubscribed cores make everything slower, not faster.
export OMP_NUM_THREADS ?= 1
export MKL_NUM_THREADS ?= $(OMP_NUM_THREADS)

.PHONY: .venv venv test lint demo clean

.venv venv: $(INSTALLED)

$(PY):
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --upgrade pip

# Reinstall only when requirements.txt is newer than the last successful install.
$(STAMP): requirements.txt | $(PY)
	$(PY) -m pip install -r requirements.txt
	touch $@

# Offline: no index, no build isolation (the pinned setuptools of requirements.txt builds it), no
# dependencies (requirements.txt has them). The egg-info is built outside the tree.
$(INSTALLED): setup.py setup.cfg $(STAMP)
	$(PY) -m pip install --quiet --no-index --no-deps --no-build-isolation --editable .
	touch $@

lint: $(STAMP)
	$(VENV)/bin/ruff check .

# pytest exit 5 (no tests collected) is a failure here: an empty suite proves nothing.
test: lint $(INSTALLED)
	$(VENV)/bin/pytest $(PYTEST_ARGS) || { status=$$?; \
	  if [ $$status -eq 5 ]; then echo "make test: pytest collected no tests (exit 5), failing" >&2; fi; \
	  exit $$status; }

# The node demo: synthetic bag -> the real labcl_node with the shipped model -> recorded outputs.
demo: $(INSTALLED)
	$(PY) -m labcl_ros.tools.demo

clean:
	rm -rf build install log .pytest_cache .ruff_cache *.egg-info
