"""Domain randomisation as a Gymnasium wrapper, for any trainer (vectorised or not)."""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np

from m2td3.errors import M2TD3Error
from m2td3.scenarios.env import UncertainEnv

#: Mixed with the reset seed so ω is drawn from a stream of its own, not the initial state's.
OMEGA_STREAM = 0x6F6D6567


class RandomOmega(gym.Wrapper):
    """A fresh ω ~ U(Ω) at every reset that gives none, the vectorisers' autoresets included.

    ``gymnasium.make_vec("m2td3/Hopper-2-v0", num_envs=8, wrappers=[RandomOmega])`` trains DR
    with any vectorised trainer: each sub-env draws its own ω at each of its episodes. A reset
    with ``seed=s`` restarts the draws from ``s`` (reproducible); an explicit
    ``options={"omega": ω}`` is used as given.
    """

    def __init__(self, env: gym.Env, seed: int | None = None) -> None:
        super().__init__(env)
        if not isinstance(env.unwrapped, UncertainEnv):
            raise M2TD3Error(
                "RandomOmega draws model parameters; wrap a model-parameter scenario env "
                "(m2td3/<name>-v0 of `m2td3 scenarios`), not an adversarial-force env"
            )
        self._omega_rng = np.random.default_rng(None if seed is None else [seed, OMEGA_STREAM])
        self._uncertainty_set = env.unwrapped.uncertainty_set  # Ω, the draws' box

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[Any, dict[str, Any]]:
        if seed is not None:
            self._omega_rng = np.random.default_rng([seed, OMEGA_STREAM])
        options = dict(options or {})
        if "omega" not in options:
            options["omega"] = self._uncertainty_set.sample(self._omega_rng)
        return self.env.reset(seed=seed, options=options)
