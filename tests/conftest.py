import os
import sys
from pathlib import Path

# One thread per process (the Makefile's settings), before any test module imports JAX or NumPy:
# `pytest` run directly would otherwise oversubscribe the cores (2 xdist workers x all threads),
# and the digests were recorded with these settings. A value the caller set is kept.
for _name, _value in {
    "OMP_NUM_THREADS": "1",
    "MKL_NUM_THREADS": "1",
    "OPENBLAS_NUM_THREADS": "1",
    "XLA_FLAGS": "--xla_cpu_multi_thread_eigen=false intra_op_parallelism_threads=1",
}.items():
    os.environ.setdefault(_name, _value)

# Helpers shared by test modules (probe data, hand-built critics) live in tests/helpers.py.
sys.path.insert(0, str(Path(__file__).parent))
