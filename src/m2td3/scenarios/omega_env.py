"""The protocol of both kinds of scenario environment, written down once.

:class:`~m2td3.scenarios.env.UncertainEnv` (model constants) and
:class:`~m2td3.scenarios.force.ForceEnv` (an external force) are both an :class:`OmegaEnv`: the
training loop, the evaluations and the learners rely on exactly this, through ``env.unwrapped``.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from typing import Any, ClassVar

import gymnasium as gym
import mujoco
import numpy as np

from m2td3.scenarios.uncertainty import UncertaintySet
from m2td3.scenarios.vector import own_omega


class OmegaEnv(gym.Env, ABC):
    """A stock MuJoCo environment (``base``) with an uncertain quantity ω ∈ Ω.

    - ``uncertainty_set``: Ω, its box and reference point;
    - ``omega``: the ω the next step runs under;
    - ``set_omega(ω)``: set it (validated, never clipped; how long it lasts depends on the kind);
    - ``reset(options={"omega": ω})``: the ω the env runs under from this reset on, until changed
      (a vectoriser's ``(num_envs, d)`` array gives each sub-env its row);
    - ``info["omega"]`` on every reset and step: the ω of that step.

    The base env's spaces, metadata, render mode, ``model`` and ``data`` are exposed as they are.
    """

    # The MuJoCo envs' render modes (checked by gymnasium.make before construction); the
    # instance takes the base env's full metadata, render_fps included.
    metadata: ClassVar[dict[str, Any]] = {
        "render_modes": ["human", "rgb_array", "depth_array", "rgbd_tuple"]
    }

    def __init__(
        self, base: gym.Env, uncertainty_set: UncertaintySet, render_mode: str | None
    ) -> None:
        self.base = base
        self.model: mujoco.MjModel = base.unwrapped.model
        self.uncertainty_set = uncertainty_set
        self.observation_space = base.observation_space
        self.action_space = base.action_space
        self.metadata = base.metadata
        self.render_mode = render_mode

    @property
    @abstractmethod
    def omega(self) -> np.ndarray:
        """The ω the next step runs under (a copy)."""

    @abstractmethod
    def set_omega(self, omega: Any) -> None:
        """Set ω; raises :class:`~m2td3.errors.M2TD3Error` on a wrong length, NaN/inf or a value
        outside Ω."""

    @property
    def data(self) -> mujoco.MjData:
        return self.base.unwrapped.data

    def split_reset_options(
        self, options: dict[str, Any] | None
    ) -> tuple[np.ndarray | None, dict[str, Any] | None]:
        """This env's validated ω from ``options["omega"]`` (None: not given) and the options
        left for the base env."""
        rest = dict(options or {})
        if "omega" not in rest:
            return None, rest or None
        omega = self.uncertainty_set.validate(own_omega(self, rest.pop("omega")))
        return omega, rest or None

    def render(self) -> Any:
        return self.base.render()

    def close(self) -> None:
        self.base.close()
