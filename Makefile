# Two commands for a fresh machine with Python 3.11 and pip:
#   make reproduce   (set up .venv if missing, run the paper's four scenarios)
#   make test        (same set-up, then the whole test suite)
PYTHON ?= python3
VENV := .venv
# Python's bytecode cache, which a host may switch off (PYTHONDONTWRITEBYTECODE=1;
# the machine this was measured on does): without it every process compiles the
# source of everything it imports (jax, numpy, scipy, matplotlib: 6.4 s of CPU
# against 2.8 s with the cache), and the suite starts some 20 of them. Written
# to .pycache/ in the checkout (ignored by git) unless PYTHONPYCACHEPREFIX is set.
export PYTHONDONTWRITEBYTECODE :=
export PYTHONPYCACHEPREFIX ?= $(CURDIR)/.pycache
BIN := $(VENV)/bin
OUT ?= out/reproduce

.PHONY: reproduce test test-fast bench bench-quick bench-sweep bench-sweep-sampled clean

$(BIN)/.installed: pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install -q --no-compile -e '.[test]'
	touch $@

reproduce: $(BIN)/.installed
	$(BIN)/mrmjax reproduce --out $(OUT)

test: $(BIN)/.installed
	$(BIN)/python -m pytest -q -n 2 --dist loadscope --no-loadscope-reorder

test-fast: $(BIN)/.installed
	$(BIN)/python -m pytest -q -n 2 --dist loadscope --no-loadscope-reorder -m "not slow"

bench: $(BIN)/.installed
	$(BIN)/python benchmarks/run.py
	$(BIN)/python benchmarks/sweep_small.py
	$(BIN)/python benchmarks/generic_path.py

bench-sweep: $(BIN)/.installed
	$(BIN)/python benchmarks/sweep_small.py

bench-sweep-sampled: $(BIN)/.installed
	$(BIN)/python benchmarks/sweep_sampled.py

bench-quick: $(BIN)/.installed
	$(BIN)/python benchmarks/quick.py

clean:
	rm -rf $(VENV) out .pycache .jax_cache
