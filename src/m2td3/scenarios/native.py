"""Gymnasium MuJoCo v5 dynamics restated over a batch of (model, data) pairs.

The ``native`` backend of :class:`~m2td3.scenarios.vector.OmegaVectorEnv` steps each sub-env's
``MjModel``/``MjData`` directly (``ctrl`` set, ``mj_step(model, data, nstep=frame_skip)``, then
``mj_rnePostConstraint`` where the family reads ``cfrc_ext``) and computes observations,
rewards and termination **over the whole batch at once** from the data arrays, with the same
floating-point operations in the same order as Gymnasium 1.x's v5 classes (``half_cheetah_v5.py``,
``hopper_v5.py``, ``walker2d_v5.py``, ``ant_v5.py``, ``humanoidstandup_v5.py``,
``inverted_pendulum_v5.py``, ``swimmer_v5.py``), so every bit agrees with the ``gymnasium``
backend (tests/test_vector_env.py checks it step by step for every scenario and force env).

Resets draw from a per-sub-env generator seeded as ``gymnasium.Env.reset(seed=...)`` seeds
``np_random``, in the order of each class's ``reset_model`` (uniform qpos noise, then uniform or
normal qvel noise), then ``mj_forward`` as ``MujocoEnv.set_state`` does.

A family's constants (reward weights, healthy ranges, noise scale, ...) are the env class's
constructor defaults overridden by the registered spec's kwargs and the scenario's
``base_kwargs``, i.e. exactly what ``gymnasium.make`` passes; nothing is read from private
attributes.
"""

from __future__ import annotations

import inspect
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, cast

import gymnasium as gym
import mujoco
import numpy as np

from m2td3.scenarios.models import env_creator

if TYPE_CHECKING:
    from gymnasium.envs.mujoco.mujoco_env import MujocoEnv

#: Base env id -> family name; ids not listed here run on the ``gymnasium`` backend only.
NATIVE_FAMILIES: dict[str, str] = {
    "Ant-v5": "ant",
    "HalfCheetah-v5": "half_cheetah",
    "Hopper-v5": "hopper",
    "HumanoidStandup-v5": "humanoid_standup",
    "InvertedPendulum-v5": "inverted_pendulum",
    "Swimmer-v5": "swimmer",
    "Walker2d-v5": "walker2d",
}


def env_constants(base_env_id: str, base_kwargs: dict[str, Any]) -> dict[str, Any]:
    """The constructor arguments ``gymnasium.make(base_env_id, **base_kwargs)`` would use."""
    creator = env_creator(base_env_id)  # a class: its signature is its __init__'s, less self
    defaults = {
        name: p.default
        for name, p in inspect.signature(creator).parameters.items()
        if p.default is not inspect.Parameter.empty
    }
    return {**defaults, **gym.spec(base_env_id).kwargs, **base_kwargs}


@dataclass
class Batch:
    """The data arrays a family reads, gathered over the sub-envs being stepped."""

    qpos: np.ndarray
    qvel: np.ndarray
    cfrc_ext: np.ndarray | None = None
    cinert: np.ndarray | None = None
    cvel: np.ndarray | None = None
    qfrc_actuator: np.ndarray | None = None
    ctrl: np.ndarray | None = None
    body_xy: np.ndarray | None = None


def gathered(field: np.ndarray | None) -> np.ndarray:
    """A :class:`Batch` field the family reads (None only where its family gathers none)."""
    assert field is not None, "the family gathers every field it reads"
    return field


def _within(value: np.ndarray, bounds: Sequence[float]) -> np.ndarray:
    low, high = bounds
    return (low < value) & (value < high)


class Family:
    """One v5 env class over a batch. Subclasses restate its ``_get_obs`` (``observe``) and the
    reward and termination of its ``step`` (``outcome``)."""

    #: "uniform" or "normal": the distribution of the qvel noise in ``reset_model``.
    qvel_noise = "uniform"
    #: Whether ``step`` reads force quantities (``cfrc_ext``, ``cinert``, ``cvel``...).
    reads_forces = False
    #: Where ``step`` measures the displacement: "qpos_x", "qpos_xy", "body_xy" or None.
    displacement: str | None = "qpos_x"

    def __init__(self, constants: dict[str, Any], model: mujoco.MjModel, frame_skip: int):
        self.c = constants
        self.dt = model.opt.timestep * frame_skip
        self.timestep = model.opt.timestep
        self.noise = constants["reset_noise_scale"]

    def position_before(
        self, datas: Sequence[mujoco.MjData], qpos: Sequence[np.ndarray]
    ) -> np.ndarray | None:
        if self.displacement == "qpos_x":
            return np.array([q[0] for q in qpos])
        if self.displacement == "qpos_xy":
            return np.array([q[0:2] for q in qpos])
        return None

    def gather(
        self, datas: Sequence[mujoco.MjData], qpos: Sequence[np.ndarray], qvel: Sequence[np.ndarray]
    ) -> Batch:
        batch = Batch(np.array(qpos), np.array(qvel))
        if self.reads_forces:
            batch.cfrc_ext = np.array([d.cfrc_ext for d in datas])
        return batch

    def observe(self, s: Batch) -> np.ndarray:
        raise NotImplementedError

    def outcome(
        self, before: np.ndarray | None, s: Batch, actions: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """(reward, terminated) of each row."""
        raise NotImplementedError

    def control_cost(self, actions: np.ndarray) -> np.ndarray:
        # ``w * np.sum(np.square(action))``; a float32 action keeps float32 here, as there.
        return self.c["ctrl_cost_weight"] * np.sum(np.square(actions), axis=1)

    def x_velocity(self, before: np.ndarray, s: Batch) -> np.ndarray:
        return (s.qpos[:, 0] - before) / self.dt


class HalfCheetah(Family):
    qvel_noise = "normal"

    def observe(self, s: Batch) -> np.ndarray:
        position = s.qpos[:, 1:] if self.c["exclude_current_positions_from_observation"] else s.qpos
        return np.concatenate((position, s.qvel), axis=1)

    def outcome(self, before, s, actions):
        forward_reward = self.c["forward_reward_weight"] * self.x_velocity(before, s)
        reward = forward_reward - self.control_cost(actions)
        return reward, np.zeros(len(reward), bool)


class Hopper(Family):
    def observe(self, s: Batch) -> np.ndarray:
        position = s.qpos[:, 1:] if self.c["exclude_current_positions_from_observation"] else s.qpos
        return np.concatenate((position, np.clip(s.qvel, -10, 10)), axis=1)

    def is_healthy(self, s: Batch) -> np.ndarray:
        state = np.concatenate((s.qpos, s.qvel), axis=1)[:, 2:]
        healthy_state = np.all(_within(state, self.c["healthy_state_range"]), axis=1)
        healthy_z = _within(s.qpos[:, 1], self.c["healthy_z_range"])
        healthy_angle = _within(s.qpos[:, 2], self.c["healthy_angle_range"])
        return healthy_state & healthy_z & healthy_angle

    def outcome(self, before, s, actions):
        healthy = self.is_healthy(s)
        forward_reward = self.c["forward_reward_weight"] * self.x_velocity(before, s)
        rewards = forward_reward + healthy * self.c["healthy_reward"]
        reward = rewards - self.control_cost(actions)
        return reward, ~healthy & bool(self.c["terminate_when_unhealthy"])


class Walker2d(Hopper):
    def is_healthy(self, s: Batch) -> np.ndarray:
        healthy_z = _within(s.qpos[:, 1], self.c["healthy_z_range"])
        healthy_angle = _within(s.qpos[:, 2], self.c["healthy_angle_range"])
        return healthy_z & healthy_angle


class Swimmer(Family):
    displacement = "qpos_xy"

    def observe(self, s: Batch) -> np.ndarray:
        position = s.qpos[:, 2:] if self.c["exclude_current_positions_from_observation"] else s.qpos
        return np.concatenate((position, s.qvel), axis=1)

    def outcome(self, before, s, actions):
        x_velocity = ((s.qpos[:, 0:2] - before) / self.dt)[:, 0]
        forward_reward = self.c["forward_reward_weight"] * x_velocity
        reward = forward_reward - self.control_cost(actions)
        return reward, np.zeros(len(reward), bool)


class InvertedPendulum(Family):
    displacement = None

    def observe(self, s: Batch) -> np.ndarray:
        return np.concatenate((s.qpos, s.qvel), axis=1)

    def outcome(self, before, s, actions):
        observation = self.observe(s)
        terminated = ~np.isfinite(observation).all(axis=1) | (np.abs(observation[:, 1]) > 0.2)
        return (~terminated).astype(np.int64), terminated


class Ant(Family):
    qvel_noise = "normal"
    reads_forces = True
    displacement = "body_xy"

    def __init__(self, constants, model, frame_skip):
        super().__init__(constants, model, frame_skip)
        body = constants["main_body"]
        self.main_body = (
            mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, body)
            if isinstance(body, str)
            else int(body)
        )

    def position_before(self, datas, qpos):
        return np.array([d.xpos[self.main_body, :2] for d in datas])

    def gather(self, datas, qpos, qvel):
        batch = super().gather(datas, qpos, qvel)
        batch.body_xy = np.array([d.xpos[self.main_body, :2] for d in datas])  # after the step
        return batch

    def contact_forces(self, s: Batch) -> np.ndarray:
        low, high = self.c["contact_force_range"]
        return np.clip(gathered(s.cfrc_ext), low, high)

    def observe(self, s: Batch) -> np.ndarray:
        position = s.qpos[:, 2:] if self.c["exclude_current_positions_from_observation"] else s.qpos
        parts = [position, s.qvel]
        if self.c["include_cfrc_ext_in_observation"]:
            parts.append(self.contact_forces(s)[:, 1:].reshape(len(s.qpos), -1))
        return np.concatenate(parts, axis=1)

    def outcome(self, before, s, actions):
        x_velocity = ((s.body_xy - before) / self.dt)[:, 0]
        state = np.concatenate((s.qpos, s.qvel), axis=1)
        low, high = self.c["healthy_z_range"]
        healthy = np.isfinite(state).all(axis=1) & (low <= state[:, 2]) & (state[:, 2] <= high)
        forward_reward = x_velocity * self.c["forward_reward_weight"]
        rewards = forward_reward + healthy * self.c["healthy_reward"]
        contact = self.contact_forces(s).reshape(len(s.qpos), -1)
        contact_cost = self.c["contact_cost_weight"] * np.sum(np.square(contact), axis=1)
        costs = self.control_cost(actions) + contact_cost
        return rewards - costs, ~healthy & bool(self.c["terminate_when_unhealthy"])


class HumanoidStandup(Family):
    reads_forces = True
    displacement = None

    def gather(self, datas, qpos, qvel):
        batch = super().gather(datas, qpos, qvel)
        batch.cinert = np.array([d.cinert for d in datas])
        batch.cvel = np.array([d.cvel for d in datas])
        batch.qfrc_actuator = np.array([d.qfrc_actuator for d in datas])
        batch.ctrl = np.array([d.ctrl for d in datas])
        return batch

    def observe(self, s: Batch) -> np.ndarray:
        n = len(s.qpos)
        position = s.qpos[:, 2:] if self.c["exclude_current_positions_from_observation"] else s.qpos
        parts = [position, s.qvel]
        if self.c["include_cinert_in_observation"]:
            parts.append(gathered(s.cinert)[:, 1:].reshape(n, -1))
        if self.c["include_cvel_in_observation"]:
            parts.append(gathered(s.cvel)[:, 1:].reshape(n, -1))
        if self.c["include_qfrc_actuator_in_observation"]:
            parts.append(gathered(s.qfrc_actuator)[:, 6:])
        if self.c["include_cfrc_ext_in_observation"]:
            parts.append(gathered(s.cfrc_ext)[:, 1:].reshape(n, -1))
        return np.concatenate(parts, axis=1)

    def outcome(self, before, s, actions):
        n = len(s.qpos)
        uph_cost = (s.qpos[:, 2] - 0) / self.timestep
        quad_ctrl_cost = self.c["ctrl_cost_weight"] * np.square(s.ctrl).sum(axis=1)
        impact = np.square(s.cfrc_ext).reshape(n, -1).sum(axis=1)
        quad_impact_cost = self.c["impact_cost_weight"] * impact
        low, high = self.c["impact_cost_range"]
        quad_impact_cost = np.clip(quad_impact_cost, low, high)
        reward = uph_cost - quad_ctrl_cost - quad_impact_cost + 1
        return reward, np.zeros(n, bool)


FAMILY_CLASSES: dict[str, type[Family]] = {
    "ant": Ant,
    "half_cheetah": HalfCheetah,
    "hopper": Hopper,
    "humanoid_standup": HumanoidStandup,
    "inverted_pendulum": InvertedPendulum,
    "swimmer": Swimmer,
    "walker2d": Walker2d,
}


def supports(base_env_id: str) -> bool:
    return base_env_id in NATIVE_FAMILIES


class StartStates:
    """The reset noise of ``MujocoEnv.reset_model``, the one draw every backend's start states
    come from (native here, MJX in :mod:`m2td3.scenarios.mjx_backend` and the jitted grid):
    a generator per sub-env (re-seeded when a seed is given, kept otherwise, as
    ``gymnasium.Env.reset``), uniform qpos noise, then uniform or normal qvel noise, in float64.
    Written once, so the backends' start states cannot drift apart."""

    def __init__(
        self,
        noise: float,
        normal_qvel: bool,
        init_qpos: np.ndarray,
        init_qvel: np.ndarray,
        count: int,
    ):
        self.noise, self.normal_qvel = noise, normal_qvel
        self.init_qpos, self.init_qvel = init_qpos.copy(), init_qvel.copy()
        self.generators: list[np.random.Generator | None] = [None] * count

    @classmethod
    def of(
        cls, base_env_id: str, base_kwargs: dict[str, Any], base: gym.Env, count: int
    ) -> StartStates:
        """The start states of ``count`` sub-envs of ``base`` (a built base env)."""
        constants = env_constants(base_env_id, base_kwargs)
        family = FAMILY_CLASSES[NATIVE_FAMILIES[base_env_id]]
        env = cast("MujocoEnv", base.unwrapped)
        return cls(
            constants["reset_noise_scale"],
            family.qvel_noise == "normal",
            env.init_qpos,
            env.init_qvel,
            count,
        )

    def draw(
        self, indices: Sequence[int], seeds: Sequence[int | None]
    ) -> tuple[np.ndarray, np.ndarray]:
        """(qpos, qvel) rows of the sub-envs ``indices``."""
        noise, nq, nv = self.noise, len(self.init_qpos), len(self.init_qvel)
        qpos, qvel = np.empty((len(indices), nq)), np.empty((len(indices), nv))
        for row, (i, seed) in enumerate(zip(indices, seeds)):
            rng = self.generators[i]
            if seed is not None or rng is None:  # gymnasium.Env.reset
                rng = self.generators[i] = gym.utils.seeding.np_random(seed)[0]
            qpos[row] = self.init_qpos + rng.uniform(low=-noise, high=noise, size=nq)
            if self.normal_qvel:
                qvel[row] = self.init_qvel + noise * rng.standard_normal(nv)
            else:
                qvel[row] = self.init_qvel + rng.uniform(low=-noise, high=noise, size=nv)
        return qpos, qvel


class NativeDynamics:
    """Reset and step of a list of (model, data) pairs of one base env, batched.

    ``before_step(i)`` / ``after_step(i)`` are the hooks of the ω kind (an external force is
    written before a step and cleared after it)."""

    def __init__(
        self,
        base_env_id: str,
        base_kwargs: dict[str, Any],
        models: Sequence[mujoco.MjModel],
        datas: Sequence[mujoco.MjData],
        frame_skip: int,
        init_qpos: np.ndarray,
        init_qvel: np.ndarray,
    ):
        constants = env_constants(base_env_id, base_kwargs)
        self.family = FAMILY_CLASSES[NATIVE_FAMILIES[base_env_id]](constants, models[0], frame_skip)
        self.models, self.datas = list(models), list(datas)
        # Views into each MjData, made once: a property access costs about a microsecond.
        self.ctrls = [d.ctrl for d in self.datas]
        self.qpos, self.qvel = [d.qpos for d in self.datas], [d.qvel for d in self.datas]
        self.frame_skip = frame_skip
        normal_qvel = self.family.qvel_noise == "normal"
        self.starts = StartStates(self.family.noise, normal_qvel, init_qpos, init_qvel, len(models))

    def reset(self, indices: Sequence[int], seeds: Sequence[int | None]) -> np.ndarray:
        """``MujocoEnv.reset`` of each sub-env in ``indices``; their observations."""
        qpos_rows, qvel_rows = self.starts.draw(indices, seeds)
        for i, qpos, qvel in zip(indices, qpos_rows, qvel_rows):
            model, data = self.models[i], self.datas[i]
            mujoco.mj_resetData(model, data)
            data.qpos[:] = qpos
            data.qvel[:] = qvel
            mujoco.mj_forward(model, data)
        return self.family.observe(self._gather(indices))

    def _gather(self, indices: Sequence[int]) -> Batch:
        return self.family.gather(
            [self.datas[i] for i in indices],
            [self.qpos[i] for i in indices],
            [self.qvel[i] for i in indices],
        )

    def step(
        self,
        indices: Sequence[int],
        actions: np.ndarray,
        before_step: Callable[[int], None] | None = None,
        after_step: Callable[[int], None] | None = None,
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """One env step of each sub-env in ``indices`` with its row of ``actions``:
        (observations, rewards, terminated)."""
        where = indices.tolist() if isinstance(indices, np.ndarray) else list(indices)
        datas = [self.datas[i] for i in where]
        qpos = [self.qpos[i] for i in where]
        before = self.family.position_before(datas, qpos)
        post = self.family.reads_forces
        step, skip = mujoco.mj_step, self.frame_skip
        for i, data, action in zip(where, datas, actions):
            model = self.models[i]
            if before_step is not None:
                before_step(i)
            self.ctrls[i][:] = action
            step(model, data, nstep=skip)
            if post:  # cfrc_ext, cacc, cfrc_int are computed only on request
                mujoco.mj_rnePostConstraint(model, data)
            if after_step is not None:
                after_step(i)
        state = self._gather(where)
        reward, terminated = self.family.outcome(before, state, actions)
        return self.family.observe(state), reward, terminated


def make_dynamics(scenario: Any, envs: Sequence[Any]) -> NativeDynamics:
    """The ``native`` backend's dynamics over the scenario envs ``envs`` (their models and
    data, stepped in place)."""
    first = cast("MujocoEnv", envs[0].base.unwrapped)
    return NativeDynamics(
        scenario.base_env_id,
        getattr(scenario, "base_kwargs", {}),
        [env.model for env in envs],
        [env.data for env in envs],
        first.frame_skip,
        first.init_qpos,
        first.init_qvel,
    )
