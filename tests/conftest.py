import os
import sys
from pathlib import Path

# Helpers shared by test modules (probe data, hand-built critics) live in tests/helpers.py.
sys.path.insert(0, str(Path(__file__).parent))

# Under pytest-xdist, each worker on a core of its own (before JAX is imported): JAX sizes its
# CPU thread pool by the process's affinity and XLA_FLAGS does not cap it, so two unpinned
# workers would each run several busy threads on the same two cores.
_worker = os.environ.get("PYTEST_XDIST_WORKER", "")
if _worker.startswith("gw") and hasattr(os, "sched_getaffinity"):
    _cores = sorted(os.sched_getaffinity(0))
    if len(_cores) > 1:
        os.sched_setaffinity(0, {_cores[int(_worker[2:]) % len(_cores)]})
