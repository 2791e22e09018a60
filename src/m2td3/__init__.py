"""M2TD3: worst-case robust reinforcement learning under model misspecification.

The Python API (docs/api.md): :func:`train`, :func:`load_run`, :func:`evaluate`, :class:`Run`,
:class:`WorstCase`, :class:`Snapshot`, :func:`register_algorithm` (docs/algorithms.md). They are
imported on first use, so ``import m2td3`` (which registers the Gymnasium ids
``m2td3/<scenario>-v0``) stays light. :func:`register_scenario` makes your own uncertainty set a
scenario every door takes by name (docs/scenarios.md).
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

from m2td3 import scenarios  # registers the Gymnasium ids m2td3/<scenario>-v0
from m2td3.errors import M2TD3Error
from m2td3.scenarios import register_scenario

if TYPE_CHECKING:
    from m2td3.api import (
        Run,
        Snapshot,
        WorstCase,
        evaluate,
        load_run,
        register_algorithm,
        train,
    )

__version__ = "0.1.0"
__all__ = [
    "M2TD3Error",
    "Run",
    "Snapshot",
    "WorstCase",
    "__version__",
    "evaluate",
    "load_run",
    "register_algorithm",
    "register_scenario",
    "scenarios",
    "train",
]

_API = ("Run", "Snapshot", "WorstCase", "evaluate", "load_run", "register_algorithm", "train")


def __getattr__(name: str) -> Any:
    if name in _API:
        from m2td3 import api

        return getattr(api, name)
    raise AttributeError(f"module 'm2td3' has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_API))
