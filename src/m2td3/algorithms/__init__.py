"""Learners as pure, jit-compiled functions; ``make_algorithm(name, ...)`` builds one by name."""

from __future__ import annotations

from collections.abc import Callable

from m2td3.algorithms.adversarial import make_m2ddpg_adversarial, make_m2td3_adversarial
from m2td3.algorithms.base import Algorithm, Batch, EnvSpec, Hyperparameters, LearnerState
from m2td3.algorithms.m2td3 import make_m2ddpg, make_m2td3, make_soft_m2td3
from m2td3.algorithms.m3ddpg import make_m3ddpg
from m2td3.algorithms.presets import PRESETS, preset_hyperparameters
from m2td3.algorithms.rarl import make_rarl_ddpg, make_rarl_td3, make_td3_attack
from m2td3.algorithms.td3 import make_dr, make_td3
from m2td3.errors import M2TD3Error

#: algorithm name -> builder(spec, hyperparameters, total_steps)
ALGORITHMS: dict[str, Callable[[EnvSpec, Hyperparameters, int], Algorithm]] = {
    "td3": make_td3,
    "dr": make_dr,
    "m2td3": make_m2td3,
    "soft-m2td3": make_soft_m2td3,
    "m2ddpg": make_m2ddpg,
    "m3ddpg": make_m3ddpg,
    "rarl-ddpg": make_rarl_ddpg,
    "rarl-td3": make_rarl_td3,
    "m2td3-adv": make_m2td3_adversarial,
    "m2ddpg-adv": make_m2ddpg_adversarial,
    "td3-attack": make_td3_attack,
}


#: On-policy methods run by training.onpolicy (they are not an ``Algorithm`` record).
ON_POLICY = ("rarl-trpo",)


def make_algorithm(name: str, spec: EnvSpec, hp: Hyperparameters, total_steps: int) -> Algorithm:
    if name not in ALGORITHMS:
        raise M2TD3Error(f"unknown algorithm {name!r}; choose one of: {', '.join(ALGORITHMS)}")
    return ALGORITHMS[name](spec, hp, total_steps)


__all__ = [
    "ALGORITHMS",
    "ON_POLICY",
    "PRESETS",
    "Algorithm",
    "Batch",
    "EnvSpec",
    "Hyperparameters",
    "LearnerState",
    "make_algorithm",
    "preset_hyperparameters",
]
