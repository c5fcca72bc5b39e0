# Two commands on a fresh machine: `make demo` and `make test`.
# Each creates or refreshes .venv and installs what it needs.
PYTHON ?= python3
VENV ?= .venv
# This machine has a local CPU wheel of torch 2.13.0; elsewhere override, e.g.
#   make test TORCH_SPEC="torch==2.5.1 --index-url https://download.pytorch.org/whl/cpu"
TORCH_SPEC ?= torch==2.13.0
PY := $(VENV)/bin/python
STAMP := $(VENV)/.mrt-installed
SEED ?= 0
OUT ?= out/demo

.PHONY: install test demo bench clean

$(STAMP): pyproject.toml Makefile
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet $(TORCH_SPEC)
	$(PY) -m pip install --quiet -e ".[test,cluster,logging,deploy]"
	touch $(STAMP)

install: $(STAMP)

# One pytest worker per core (pytest-xdist), each torch op single-threaded: the suite is
# mostly small single-threaded training runs, so this halves its time on 2 cores.
PYTEST_ARGS ?= -n auto --dist loadfile

test: $(STAMP)
	OMP_NUM_THREADS=1 $(PY) -m pytest -q $(PYTEST_ARGS)

# The bundled policies where shipped (mrt_deploy/bundled/), beside the classical controllers on
# the same seed; `make demo DEMO_ARGS=--classical` runs A*, pure pursuit and Kanayama only.
DEMO_ARGS ?=

demo: $(STAMP)
	$(VENV)/bin/mrt demo --seed $(SEED) --out $(OUT) $(DEMO_ARGS)

bench: $(STAMP)
	$(PY) benchmarks/env_throughput.py

clean:
	rm -rf $(VENV) out .pytest_cache
