# Two commands do all set-up on a fresh machine: `make demo` and `make test`.
PYTHON ?= python3
VENV ?= .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed

.PHONY: install test demo bench wheel clean

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --upgrade pip setuptools wheel
	# The CPU build of torch lies on this machine's disk; install it before anything can pull a CUDA build.
	$(PY) -m pip install torch==2.13.0
	$(PY) -m pip install -e '.[test]'
	touch $(STAMP)

install: $(STAMP)

# One torch/OpenMP thread per process: the suite starts worker processes (DataLoader workers,
# a 2-rank DDP run, eval.py subprocesses) and on 2 cores oversubscribed OpenMP threads spin
# each other to a crawl; single-threaded runs are fast and give the same numbers.
# The exactness tests run again under torch's other CPU code paths (ATEN_CPU_CAPABILITY), so
# every machine also exercises the vector widths it does not pick by itself: a result that
# depends on the CPU fails here, not on the next machine.
EXACTNESS := tests/compat tests/features tests/inference tests/training/test_examples.py

test: $(STAMP)
	OMP_NUM_THREADS=1 MKL_NUM_THREADS=1 $(PY) -m pytest -q tests
	for cap in avx2 default; do \
	  echo "exactness tests with ATEN_CPU_CAPABILITY=$$cap"; \
	  ATEN_CPU_CAPABILITY=$$cap OMP_NUM_THREADS=1 MKL_NUM_THREADS=1 $(PY) -m pytest -q -p no:cacheprovider $(EXACTNESS) || exit 1; \
	done

demo: $(STAMP)
	$(PY) -m dpm4d_torch.demo

bench: $(STAMP)
	$(PY) -m dpm4d_torch.bench all

# dist/dpm4d_torch-*.whl: the package with its configs and the C kernels prebuilt (setup.py)
wheel: $(STAMP)
	$(PY) -m pip wheel --no-deps --no-build-isolation . -w dist

clean:
	rm -rf $(VENV) outputs multirun build dist
