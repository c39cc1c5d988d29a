# Two commands do everything on a fresh machine: `make demo` and `make test`.
# Each creates .venv if it is missing and installs the package into it (editable, with tests).
PYTHON ?= python3
VENV   := .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.installed-stamp
# Headless and CPU-only, so the same commands work on a laptop, a server and CI.
RUN    := MPLBACKEND=Agg JAX_PLATFORMS=cpu

.PHONY: install demo test lab bench figures clean

install: $(STAMP)

$(STAMP): pyproject.toml
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -e ".[test]"
	touch $(STAMP)

demo: $(STAMP)
	$(RUN) $(PY) -m minicrl demo --out runs/demo

test: $(STAMP)
	$(RUN) MINICRL_FAST=1 $(PY) -m pytest -q

lab: $(STAMP)
	$(VENV)/bin/jupyter lab notebooks

bench: $(STAMP)
	$(RUN) $(PY) benchmarks/grid.py

figures: $(STAMP)
	$(RUN) $(PY) benchmarks/figures.py --out docs/front.png

clean:
	rm -rf runs .pytest_cache
