# Everything runs in a local virtualenv made on first use.
PY ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
BENCH_STAMP := $(VENV)/.installed-bench
export MUJOCO_GL ?= egl
export JAX_COMPILATION_CACHE_DIR ?= $(CURDIR)/.jax_cache

.PHONY: install run test test-all bench bench-e2e clean

# pip's own chatter (and a machine's index warnings) go to a log; its tail is shown if it fails.
INSTALL_FAILED = { tail -n 40 $(VENV)/install.log; echo "make: the install failed; its log: $(VENV)/install.log"; exit 1; }
$(STAMP): pyproject.toml
	@echo "make: installing the pinned packages into $(VENV) (first use, a few minutes; log: $(VENV)/install.log)"
	@$(PY) -m venv $(VENV)
	@{ $(BIN)/pip install --upgrade pip && $(BIN)/pip install -e ".[test]"; } > $(VENV)/install.log 2>&1 \
	  || $(INSTALL_FAILED)
	@touch $(STAMP)
	@echo "make: installed"

install: $(STAMP)

# PyTorch only for the benchmarks' side-by-side encoder timings (the bench extra).
$(BENCH_STAMP): $(STAMP)
	@echo "make: installing the bench extra (PyTorch, CPU) into $(VENV) (log: $(VENV)/install.log)"
	@$(BIN)/pip install -e ".[test,bench]" >> $(VENV)/install.log 2>&1 \
	  || $(INSTALL_FAILED)
	@touch $(BENCH_STAMP)

run: $(STAMP)
	$(BIN)/python -m experiments.run $(ARGS)

test: $(STAMP)
	$(BIN)/python -m pytest -q -m "not slow" -n 2 --dist loadfile --durations=25 $(ARGS)

test-all: $(STAMP)
	$(BIN)/python -m pytest -q $(ARGS)

bench: $(BENCH_STAMP)
	$(BIN)/python -m experiments.benchmarks.bench $(ARGS)

bench-e2e: $(STAMP)
	$(BIN)/python -m experiments.benchmarks.bench --e2e $(ARGS)

clean:
	rm -rf $(VENV) .jax_cache .pytest_cache
