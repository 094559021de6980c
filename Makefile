# Two set-up commands for a fresh machine (see README):  make demo  /  make test
VENV ?= .venv
PY := $(VENV)/bin/python
PYTHON ?= python3

.PHONY: demo test bench install build warm compat clean

$(VENV)/.installed: pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	# torch first, pinned: the CPU build of 2.13.0 lies on this machine's disk (a bare requirement would
	# pull a multi-GB CUDA build)
	$(PY) -m pip install -q torch==2.13.0
	$(PY) -m pip install -q -e ".[dev,render,train,rllib,torchrl,benchmarl]"
	$(PY) -m pip install -q --no-deps benchmarl==1.5.2
	# compile the kernels ahead of time into convex_nav/_compiled*.so (numba's pycc), so that a first run
	# loads them instead of compiling for a minute (README, "Cold start"); it fills numba's cache too
	$(PY) -m convex_nav._build
	touch $@

install: $(VENV)/.installed

# rebuild the compiled kernels when a kernel module changed (else they are not used: numba compiles)
build: $(VENV)/.installed
	$(PY) -m convex_nav._build --if-stale

# re-warm numba's kernel cache (for the JIT fallback, e.g. with another NUMBA_CACHE_DIR)
warm: $(VENV)/.installed
	$(PY) -m convex_nav._build --warm-only

demo: build
	$(PY) -m train.demo

test: build
	$(PY) -m pytest -q -n 2

bench: $(VENV)/.installed
	$(PY) -m pip install -q -e ".[bench]"
	$(PY) -m benchmarks.distance --json
	$(PY) -m benchmarks.cold_start --json
	$(PY) -m benchmarks.env --json
	$(PY) -m benchmarks.shield --json

# The oldest and newest PettingZoo / Gymnasium (and numba / numpy) the pins in pyproject.toml allow, each
# in its own small venv, through the PettingZoo API tests and the registration tests (not the whole suite;
# PettingZoo 1.24 has no environment registry, so the oldest job skips the test that uses one; mpe2 is not
# installed in these venvs, so both skip the mpe2-names test, which the main suite runs).
COMPAT_OLDEST := pettingzoo==1.24.3 gymnasium==1.0.0 numba==0.60.0 numpy==1.26.4
COMPAT_NEWEST := pettingzoo==1.28.0 gymnasium==1.4.0
COMPAT_TESTS := tests/test_env.py tests/test_shield_env.py tests/test_packaging.py
COMPAT_DEPS := 'pytest>=8' 'hypothesis>=6.100' 'pytest-xdist>=3' 'cloudpickle>=3'

compat:
	for which in oldest newest; do \
	  if [ $$which = oldest ]; then pins='$(COMPAT_OLDEST)'; else pins='$(COMPAT_NEWEST)'; fi; \
	  v=.venv-compat-$$which; \
	  $(PYTHON) -m venv $$v && $$v/bin/python -m pip install -q --upgrade pip && \
	  $$v/bin/python -m pip install -q -e . $(COMPAT_DEPS) $$pins && \
	  $$v/bin/python -c "import numba, numpy, pettingzoo, gymnasium; print('compat $$which:', 'pettingzoo', pettingzoo.__version__, 'gymnasium', gymnasium.__version__, 'numba', numba.__version__, 'numpy', numpy.__version__)" && \
	  if [ $$which = oldest ]; then skip="--deselect tests/test_env.py::test_aec_module_and_registry"; else skip=""; fi; \
	  NUMBA_CACHE_DIR=$$v/numba-cache $$v/bin/python -m pytest -q -n 2 -p no:cacheprovider $$skip $(COMPAT_TESTS) || exit 1; \
	done

clean:
	rm -rf $(VENV) .venv-compat-oldest .venv-compat-newest
