# Two set-up commands for a fresh machine (see README):  make demo  /  make test
VENV ?= .venv
PY := $(VENV)/bin/python
PYTHON ?= python3

.PHONY: demo test bench install clean

$(VENV)/.installed: pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	# torch first, pinned: the CPU build of 2.13.0 lies on this machine's disk (a bare requirement would
	# pull a multi-GB CUDA build)
	$(PY) -m pip install -q torch==2.13.0
	$(PY) -m pip install -q -e ".[dev,render,train,rllib]"
	touch $@

install: $(VENV)/.installed

demo: $(VENV)/.installed
	$(PY) -m train.demo

test: $(VENV)/.installed
	$(PY) -m pytest -q -n 2

bench: $(VENV)/.installed
	$(PY) -m pip install -q -e ".[bench]"
	$(PY) -m benchmarks.distance --json
	$(PY) -m benchmarks.env --json
	$(PY) -m benchmarks.shield --json

clean:
	rm -rf $(VENV)
