# Two entry points on a fresh machine: `make demo` and `make test`.
# Each creates its own virtual environment (.venv) from the package registries.
PYTHON ?= python3
VENV ?= .venv
BIN := $(VENV)/bin

# One thread per process: oversubscribing 2 cores made JAX updates 10-20x slower.
export OMP_NUM_THREADS := 1
export MKL_NUM_THREADS := 1
export OPENBLAS_NUM_THREADS := 1
export XLA_FLAGS := --xla_cpu_multi_thread_eigen=false intra_op_parallelism_threads=1

.PHONY: demo test test-long test-all digests lint bench install

$(BIN)/.installed: pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/pip install --quiet --upgrade pip
	$(BIN)/pip install --quiet -e ".[dev]"
	touch $@

install: $(BIN)/.installed

demo: $(BIN)/.installed
	$(BIN)/m2td3 demo

# The fast suite (about 10 minutes on 2 cores): every test but those marked `long` (end-to-end
# trainings and long agreement runs, run by `make test-all` and CI) and the opt-in `slow` runs.
FAST := not slow and not long

test: $(BIN)/.installed
	$(BIN)/ruff check .
	$(BIN)/mypy src/m2td3
	$(BIN)/python -m pytest -n 2 -q -m "$(FAST)"

# The tests `make test` leaves out (CI runs both: nothing is dropped).
test-long: $(BIN)/.installed
	$(BIN)/python -m pytest -n 2 -q -m "long and not slow"

test-all: test test-long

# This platform's bit-identity digests (JAX build, processor), recorded from the known-good
# commits, each checked out into a temporary worktree (docs/algorithms.md).
digests: $(BIN)/.installed
	$(BIN)/python benchmarks/record_updates.py --commit 7f21dbb
	$(BIN)/python benchmarks/record_reference_digests.py --commit 86fb2a9

lint: $(BIN)/.installed
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .
