"""Learners as pure, jit-compiled functions; ``make_algorithm(name, ...)`` builds one by name,
ours or one registered with ``register_algorithm`` (:mod:`m2td3.algorithms.registry`)."""

from __future__ import annotations

from m2td3.algorithms.base import Algorithm, Batch, EnvSpec, Hyperparameters, LearnerState
from m2td3.algorithms.presets import PRESETS, preset_hyperparameters
from m2td3.algorithms.registry import (
    ALGORITHMS,
    ON_POLICY,
    Builder,
    algorithm_help,
    algorithm_names,
    make_algorithm,
    register_algorithm,
)

__all__ = [
    "ALGORITHMS",
    "ON_POLICY",
    "PRESETS",
    "Algorithm",
    "Batch",
    "Builder",
    "EnvSpec",
    "Hyperparameters",
    "LearnerState",
    "algorithm_help",
    "algorithm_names",
    "make_algorithm",
    "preset_hyperparameters",
    "register_algorithm",
]
