"""Deterministic episodes of a policy function at a given ω (a policy is only ``act(obs)``)."""

from __future__ import annotations

from collections.abc import Callable

import gymnasium as gym
import numpy as np

from m2td3.scenarios import Scenario, get_scenario


def episode_return(
    policy: Callable[[np.ndarray], np.ndarray],
    scenario: str | Scenario,
    omega: np.ndarray,
    seed: int = 0,
) -> float:
    """Undiscounted return of one deterministic episode (up to the 1000-step time limit)."""
    env = gym.make(get_scenario(scenario).gym_id)
    obs, _ = env.reset(seed=seed, options={"omega": omega})
    total, done = 0.0, False
    while not done:
        obs, reward, terminated, truncated, _ = env.step(policy(obs))
        total += float(reward)
        done = terminated or truncated
    env.close()
    return total
