"""One ω per sub-environment of a Gymnasium vector environment.

Gymnasium 1.x vectorisers (``gymnasium.make_vec(..., vectorization_mode="sync" | "async")``,
``SyncVectorEnv``, ``AsyncVectorEnv``) give every sub-environment the *same* ``options`` dict on
reset, and tell a sub-environment nothing about its place. So that
``envs.reset(options={"omega": W})`` with ``W`` of shape ``(num_envs, d)`` gives sub-env ``i``
the row ``W[i]``, a sub-env that receives a two-dimensional ω looks up its own position in the
vectoriser that is resetting it: its place in ``SyncVectorEnv.envs``, or the worker index of
``AsyncVectorEnv``'s worker process. Nothing else is looked up, and only for such an ω.
"""

from __future__ import annotations

import sys
from dataclasses import dataclass
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium.vector import SyncVectorEnv, async_vector_env

from m2td3.errors import M2TD3Error


@dataclass(frozen=True)
class SubEnvPosition:
    index: int
    num_envs: int | None  # None inside an async worker, which is not told the count


def sub_env_position(env: gym.Env) -> SubEnvPosition | None:
    """Where ``env`` sits in the Gymnasium vectoriser now calling it (None: not called by one)."""
    target = env.unwrapped
    frame = sys._getframe(1)
    while frame is not None:
        if frame.f_code is async_vector_env._async_worker.__code__:
            return SubEnvPosition(int(frame.f_locals["index"]), None)
        owner = frame.f_locals.get("self")
        if isinstance(owner, SyncVectorEnv):
            sub_envs = getattr(owner, "envs", ())
            for index, sub_env in enumerate(sub_envs):
                if sub_env.unwrapped is target:
                    return SubEnvPosition(index, len(sub_envs))
        frame = frame.f_back
    return None


def own_omega(env: gym.Env, omega: Any) -> Any:
    """This env's ω from reset options: a ``(d,)`` ω as given; this sub-env's row of a
    ``(num_envs, d)`` array when a vectoriser resets it."""
    try:
        array = np.asarray(omega, dtype=np.float64)
    except (TypeError, ValueError):
        return omega  # UncertaintySet.validate reports what is wrong with it
    if array.ndim != 2:
        return omega
    rows = array.shape[0]
    position = sub_env_position(env)
    if position is None:  # a plain env: (1, d) is refused like any other non-vector shape
        raise M2TD3Error(
            f"omega has shape {array.shape}: one row per sub-environment is for envs reset by "
            "a Gymnasium SyncVectorEnv or AsyncVectorEnv; give this env one ω of shape (d,)"
        )
    expected = position.num_envs
    if (expected is not None and rows != expected) or position.index >= rows:
        raise M2TD3Error(
            f"omega has {rows} row(s); give one per sub-environment "
            f"({expected if expected is not None else 'num_envs'}), shape (num_envs, d)"
        )
    return array[position.index]
