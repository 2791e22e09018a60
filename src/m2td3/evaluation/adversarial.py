"""The protagonist's return under an adversary's forces (seed Appendix J), and the worst case
over attacks: the measurement of the force setting. Training the attacks is a workflow of its own
(``m2td3.workflows.attack``), above both training and evaluation."""

from __future__ import annotations

import numpy as np

from m2td3.algorithms.rarl import action_to_omega
from m2td3.errors import M2TD3Error
from m2td3.evaluation.engine import rollout_seed
from m2td3.run_folder import Policy
from m2td3.scenarios import get_scenario
from m2td3.scenarios.spec import env_spec
from m2td3.scenarios.vector import OmegaVectorEnv

#: Point index that seeds the episodes under an adversary (the grid uses 0..P-1, its reference
#: ``evaluation.grid.REFERENCE_POINT`` and the search ``evaluation.search.SEARCH_POINT``).
ATTACK_POINT = 3_000_000


def returns_under_adversary(
    protagonist: Policy, adversary: Policy | None, scenario: str, episodes: int = 10, seed: int = 0
) -> np.ndarray:
    """Deterministic episodes in lockstep on one vector env; ``adversary(obs) -> a ∈ [-1, 1]^k``
    picks each step's force (None: no force). Returns the undiscounted return of each episode."""
    envs = OmegaVectorEnv(episodes, get_scenario(scenario))
    try:
        seeds = [rollout_seed(seed, ATTACK_POINT, e) for e in range(episodes)]
        obs, _ = envs.reset(seed=seeds)
        spec = env_spec(envs)
        totals, active = np.zeros(episodes), np.ones(episodes, bool)
        while active.any():
            actions = np.asarray(protagonist(obs))
            if adversary is not None:
                forces = action_to_omega(spec, np.asarray(adversary(obs)))
                envs.set_omega(forces, active)
            obs, rewards, terminated, truncated, _ = envs.step(actions)
            totals += np.where(active, rewards, 0.0)
            active &= ~(terminated | truncated)
        return totals
    finally:
        envs.close()


def worst_of(records: list[list[float]]) -> float:
    """R_worst = min over attacks m and record times t of R(μ, ξ_{m,t})."""
    values = [v for attack in records for v in attack]
    if not values:
        raise M2TD3Error("no recorded return to take the minimum of")
    return float(min(values))
