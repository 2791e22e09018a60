"""Named hyperparameter presets (SPEC §3).

``paper`` (the default) is the seed's Algorithms 2-4 and Appendix C. ``official-code`` reproduces
where the authors' public code differs from the paper; it is never the default. Each difference is
listed in docs/algorithms.md.
"""

from __future__ import annotations

from typing import Any

from m2td3.algorithms.base import Hyperparameters
from m2td3.errors import M2TD3Error

#: preset name -> algorithm name (or "*") -> overrides of the paper defaults.
PRESETS: dict[str, dict[str, dict[str, Any]]] = {
    "paper": {"*": {}},
    "official-code": {
        "*": {
            # Refresh is checked when an episode starts (in get_omega), not in each actor update;
            # a refreshed candidate takes the mean of the other probabilities.
            "refresh_at": "episode_start",
            "refreshed_probability": "mean_of_others",
            # Time-limit ends are stored as terminal (done = terminated or truncated).
            "timeout_is_terminal": True,
            # D1: trainer.py trains only when step >= start_steps, and get_omega() (the refresh)
            # is first called after T_rand: nothing is learned during the warm-up.
            "learn_during_warmup": False,
            # D7: get_action() returns μ(s) + noise unclipped and add_memory() stores it.
            "store_clipped_action": False,
            # D8: get_action() adds one scalar rand_state.normal(0, policy_std) to every action
            # dimension (max_action is action_space.high[0], a scalar).
            "action_noise_shared": True,
            # D9: the trainer builds a fresh env and calls env.seed(seed) before every episode.
            "reset_seed": "run_seed",
            # Off-by-one details (docs/algorithms.md): _update_actor's `>=` gives ties in the
            # worst-candidate choice to the last index; HatOmegaNetwork clamps the odds at 1e-5.
            "worst_ties_to_last": True,
            "candidate_odds_floor": True,
        },
        # M2TD3: Σ_ω stays at 0.5·len (its decay is never called); Σ̃_ω = 0.2·len/2, constant.
        "m2td3": {"omega_std_decay_fraction": 0.0, "target_omega_std": 0.1},
        # D2, SoftM2TD3: _update_omega_std() in every train() call, i.e. from T_rand on, by
        # (0.5 - 0.05)·len / (max_steps / 2): 0.05·len at T_rand + max_steps/2, then constant.
        "soft-m2td3": {
            "omega_std_decay_fraction": 0.5,
            "omega_std_decay_from": "warmup_end",
            "target_omega_std": 0.1,
        },
    },
}

#: What defines a DDPG-based method (seed §C): one critic, no target smoothing, no delay.
#: Applied before the preset, so ``--set`` can still change any of them.
DDPG = {
    "n_critics": 1,
    "policy_delay": 1,
    "target_action_noise": 0.0,
    "target_omega_std_factor": 0.0,
}
ALGORITHM_DEFAULTS: dict[str, dict[str, Any]] = {
    "m2ddpg": DDPG,
    "m3ddpg": DDPG,
    "rarl-ddpg": DDPG,
    "m2ddpg-adv": DDPG,
}


def preset_hyperparameters(preset: str, algorithm: str) -> Hyperparameters:
    if preset not in PRESETS:
        raise M2TD3Error(f"unknown preset {preset!r}; choose one of: {', '.join(PRESETS)}")
    table = PRESETS[preset]
    return Hyperparameters().replace(
        **{
            **ALGORITHM_DEFAULTS.get(algorithm, {}),
            **table.get("*", {}),
            **table.get(algorithm, {}),
        }
    )
