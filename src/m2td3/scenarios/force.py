"""The adversarial external-force setting of the seed's Appendix J (after RARL's gym-adv).

Each step an adversary may push one body (the torso; the pole of InvertedPendulum) with a force
bounded by ``max_force`` per component. Only components that can move the robot are exposed:
x and z on the planar robots (a world-y force does nothing there) and x and y on Swimmer (it
swims in the horizontal plane, so z does nothing). The force is given with :meth:`set_force` and
acts during the next step only, or held from a reset with ``options={"omega": force}``; it is zero
without either.

So that the learners and the loop treat it like ω, the env is an
:class:`~m2td3.scenarios.omega_env.OmegaEnv`: the force box is its ``uncertainty_set``
(reference: zero force), ``set_omega`` is an alias of ``set_force`` and ``info["omega"]`` reports
the force of each step.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, ClassVar

import gymnasium as gym
import mujoco
import numpy as np

from m2td3.errors import M2TD3Error
from m2td3.scenarios.models import make_base_env
from m2td3.scenarios.omega_env import OmegaEnv
from m2td3.scenarios.uncertainty import UncertaintySet

AXES = {"x": 0, "y": 1, "z": 2}


@dataclass(frozen=True)
class ForceScenario:
    name: str
    base_env_id: str
    body: str
    axes: tuple[str, ...]
    max_force: float = 5.0  # gym-adv's value for HalfCheetahAdv; configurable per env

    @property
    def gym_id(self) -> str:
        return f"m2td3/{self.name}-v0"

    @property
    def dim(self) -> int:
        return len(self.axes)

    #: Seed Appendix J: 2e6 training steps; the protagonist's return recorded every 1e5.
    budget_steps: ClassVar[int] = 2_000_000
    checkpoint_interval: ClassVar[int] = 100_000

    @property
    def uncertainty_set(self) -> UncertaintySet:
        return self.force_set()

    def describe(self) -> str:
        return (
            f"{self.name} on {self.base_env_id}: adversarial force on body {self.body!r}, "
            f"components {', '.join(self.axes)}, each within ±{self.max_force:g}."
        )

    def force_set(self, max_force: float | None = None) -> UncertaintySet:
        bound = self.max_force if max_force is None else float(max_force)
        if not bound > 0:
            raise M2TD3Error(f"max_force must be > 0, got {bound}")
        return UncertaintySet(
            names=tuple(f"force {a}" for a in self.axes),
            low=np.full(self.dim, -bound),
            high=np.full(self.dim, bound),
            reference=np.zeros(self.dim),
        )


FORCE_SCENARIOS: dict[str, ForceScenario] = {
    s.name: s
    for s in [
        ForceScenario("HalfCheetahAdv", "HalfCheetah-v5", "torso", ("x", "z")),
        ForceScenario("HopperAdv", "Hopper-v5", "torso", ("x", "z")),
        ForceScenario("InvertedPendulumAdv", "InvertedPendulum-v5", "pole", ("x", "z")),
        ForceScenario("SwimmerAdv", "Swimmer-v5", "torso", ("x", "y")),
        ForceScenario("Walker2dAdv", "Walker2d-v5", "torso", ("x", "z")),
    ]
}


class ForceEnv(OmegaEnv):
    """A MuJoCo v5 environment with a bounded adversarial force on one body; ω is the force.

    Two ways to push, both validated against the force box (never clipped):

    - ``reset(options={"omega": f})`` holds the force ``f`` at every step from then on, across
      resets, until changed (like a model-parameter ω); it starts at zero;
    - :meth:`set_force` (and its alias :meth:`set_omega`) gives the force of the next step only,
      in place of the held one: an adversary's push, cleared after that step and by reset.

    ``info["omega"]`` (alias ``info["force"]``) reports the force of each step; on reset, the
    force the first step will get.
    """

    def __init__(
        self,
        scenario: str | ForceScenario,
        max_force: float | None = None,
        render_mode: str | None = None,
        **base_kwargs: Any,
    ):
        if isinstance(scenario, str):
            name = scenario.removeprefix("m2td3/").removesuffix("-v0")
            if name not in FORCE_SCENARIOS:
                raise M2TD3Error(
                    f"unknown force scenario {scenario!r}; choose one of: "
                    + ", ".join(FORCE_SCENARIOS)
                )
            scenario = FORCE_SCENARIOS[name]
        self.scenario = scenario
        base = make_base_env(scenario.base_env_id, render_mode=render_mode, **base_kwargs)
        super().__init__(base, scenario.force_set(max_force), render_mode)
        self.body = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_BODY, scenario.body)
        self.columns = np.array([AXES[a] for a in scenario.axes])
        self.force_space = gym.spaces.Box(
            self.uncertainty_set.low.astype(np.float32),
            self.uncertainty_set.high.astype(np.float32),
        )
        self._held_force = np.zeros(scenario.dim)
        self._next_step_force: np.ndarray | None = None

    @property
    def omega(self) -> np.ndarray:
        """The force of the next step: the one given by :meth:`set_force`, else the held one."""
        force = self._held_force if self._next_step_force is None else self._next_step_force
        return force.copy()

    def set_force(self, force: Any) -> None:
        """The force for the next step; shape (dim,), each component within ±max_force."""
        self._next_step_force = self.uncertainty_set.validate(force)

    def set_omega(self, omega: Any) -> None:
        """Alias of :meth:`set_force`: the learners pick a force every step."""
        self.set_force(omega)

    def _report(self, info: dict[str, Any], force: np.ndarray) -> dict[str, Any]:
        info["omega"] = force
        info["force"] = force.copy()  # the key of earlier versions
        return info

    def hold_omega(self, omega: np.ndarray | str) -> None:
        """The force held from a reset on (``"model"``: zero, the reference)."""
        self._held_force = np.zeros(self.scenario.dim) if isinstance(omega, str) else omega
        self._next_step_force = None

    def apply_step_force(self) -> np.ndarray:
        """Write this step's force into ``xfrc_applied`` (before the step); returns it."""
        force = self.omega
        self.data.xfrc_applied[self.body, self.columns] = force
        return force

    def clear_step_force(self) -> None:
        """After the step: the force is written afresh before every step."""
        self.data.xfrc_applied[self.body, :] = 0.0
        self._next_step_force = None

    def prepare_reset(self, omega: np.ndarray | str | None) -> None:
        """A reset clears the next step's push; a given force is held from then on."""
        self._next_step_force = None
        if omega is not None:
            self.hold_omega(omega)
        self.data.xfrc_applied[:] = 0.0

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed)
        held, base_options = self.split_reset_options(options)
        self.prepare_reset(held)
        obs, info = self.base.reset(seed=seed, options=base_options)
        return obs, self._report(info, self.omega)

    def step(self, action: Any):
        force = self.apply_step_force()
        obs, reward, terminated, truncated, info = self.base.step(action)
        self.clear_step_force()
        return obs, reward, terminated, truncated, self._report(info, force)
