"""The ``mjx`` backend: the scenarios' physics in JAX (MuJoCo MJX), one vmapped jitted step.

:class:`~m2td3.scenarios.vector.OmegaVectorEnv` with ``backend="mjx"`` (never the default) holds
its sub-envs as one batch of ``mjx.Data`` and steps them with one compiled program:

- **ω**: each sub-env's ω is written into its own ``MjModel`` exactly as on the native backend
  (the same :class:`~m2td3.scenarios.env.UncertainEnv` objects, so the same validation and
  fields); the batch reads the fields an ω can write (:data:`OMEGA_FIELDS`: ``body_mass`` and
  ``geom_friction``) from those models and runs each row on the shared ``mjx.Model`` with its
  own rows of those fields.
- **step**: ``ctrl`` set, ``frame_skip`` calls of ``mjx.step`` (the model's own integrator and
  solver settings), then the observations, rewards and termination of
  :mod:`m2td3.scenarios.native` restated in ``jax.numpy`` (the same formulas, here per sub-env
  and vmapped; none of the families covered reads the force quantities).
- **reset**: the qpos/qvel noise is drawn in numpy from a per-sub-env generator seeded as the
  native backend seeds it (``gymnasium.utils.seeding.np_random(seed)``, then uniform qpos noise,
  then uniform or normal qvel noise), so the start states are the native ones, rounded to
  float32. A fresh ``mjx.Data`` holds them (zero warm start and ctrl, as after
  ``mj_resetData``). Native's ``mj_forward`` after a reset has no counterpart: every
  ``mjx.step`` begins with its own forward pass, and the families covered observe only qpos
  and qvel.

It is not bit-identical to native MuJoCo: JAX computes in float32 here (native: float64) and
MJX is another implementation of the solver and the collisions. docs/scenarios.md states the
measured agreement and what may be compared across backends; tests/test_mjx.py checks it.

Families: HalfCheetah, Hopper, InvertedPendulum, Swimmer, Walker2d. Not Ant (MJX orients the
friction pyramid of a plane contact otherwise than MuJoCo, which changes the 3-D Ant's contact
forces: :data:`NOT_ON_MJX`) nor HumanoidStandup (its model uses the PGS solver, which MJX does
not implement). The force envs are not covered (their push is written into the CPU ``MjData``
by hooks).
"""

from __future__ import annotations

import contextlib
import functools
import importlib.metadata
import io
import sys
from collections.abc import Callable, Sequence
from types import ModuleType
from typing import TYPE_CHECKING, Any, cast

import gymnasium as gym
import mujoco
import numpy as np

from m2td3.errors import M2TD3Error
from m2td3.scenarios import native
from m2td3.scenarios.catalog import Scenario
from m2td3.scenarios.model_fields import resolve_parameters

if TYPE_CHECKING:
    from gymnasium.envs.mujoco.mujoco_env import MujocoEnv

#: Base env id -> family name, for the families restated here in JAX.
MJX_FAMILIES: dict[str, str] = {
    "HalfCheetah-v5": "half_cheetah",
    "Hopper-v5": "hopper",
    "InvertedPendulum-v5": "inverted_pendulum",
    "Swimmer-v5": "swimmer",
    "Walker2d-v5": "walker2d",
}
#: Why a family of the native backend is not on this one.
NOT_ON_MJX: dict[str, str] = {
    "Ant-v5": (
        "MJX gives a plane contact a tangent frame along the world axes, MuJoCo one along the "
        "geom, so the friction pyramids of Ant's slanted legs differ and so do its contact "
        "forces, observed and costed (measured from one state: cfrc_ext apart by the whole "
        "clip range, rewards by 0.18)"
    ),
    "HumanoidStandup-v5": "its model uses the PGS solver, which MJX does not implement",
}
#: The model fields an ω writes (``model_fields.ModelField``: masses and sliding friction).
OMEGA_FIELDS = ("body_mass", "geom_friction")
INSTALL_HINT = "pip install 'm2td3[mjx]' (mujoco-mjx, matching the installed mujoco)"

Fields = dict[str, Any]  # OMEGA_FIELDS -> a (num_envs, ...) array


@functools.cache
def load_mjx() -> tuple[ModuleType, ModuleType, ModuleType]:
    """``(jax, jax.numpy, mujoco.mjx)``, or a one-line error naming the extra to install.

    mujoco-mjx prints "Failed to import warp: ..." to stdout at import when the optional
    ``warp-lang`` (its GPU kernels, not used here: ``impl="jax"``) is absent; those lines are
    dropped so that a command's output (a benchmark's JSON last line) stays its own. Any other
    output of the import is passed on."""
    captured = io.StringIO()
    try:
        with contextlib.redirect_stdout(captured):
            import jax
            import jax.numpy as jnp
            from mujoco import mjx
    except ImportError as error:
        raise M2TD3Error(f"backend 'mjx' needs mujoco-mjx ({error}): {INSTALL_HINT}") from None
    finally:
        for line in captured.getvalue().splitlines(keepends=True):
            if not line.startswith(("Failed to import warp", "Failed to import mujoco_warp")):
                sys.stdout.write(line)
    check_version_pair(mujoco.__version__, installed_version("mujoco-mjx"))
    return jax, jnp, mjx


def installed_version(distribution: str) -> str | None:
    """The installed version of a distribution (None: not installed)."""
    try:
        return importlib.metadata.version(distribution)
    except importlib.metadata.PackageNotFoundError:
        return None


def check_version_pair(mujoco_version: str, mjx_version: str | None) -> None:
    """One line unless mujoco and mujoco-mjx share a major.minor release: MJX reads the models
    of its own MuJoCo release, and a mismatched pair can fail on a model or step it otherwise
    (a resolver once paired mujoco 4.2.0 with mujoco-mjx 4.1.0)."""
    if mjx_version is None:  # mujoco.mjx imported from elsewhere (a source checkout): trusted
        return
    if mujoco_version.split(".")[:2] != mjx_version.split(".")[:2]:
        raise M2TD3Error(
            f"backend 'mjx' needs mujoco and mujoco-mjx of one release: mujoco {mujoco_version}, "
            f"mujoco-mjx {mjx_version} installed: pip install 'mujoco-mjx=={mujoco_version}'"
        )


def mjx_installed() -> bool:
    try:
        load_mjx()
    except M2TD3Error:
        return False
    return True


def unsupported_reason(scenario: Any) -> str | None:
    """Why ``scenario`` cannot run on ``mjx`` (None: it can)."""
    supported = ", ".join(sorted(MJX_FAMILIES))
    if not isinstance(scenario, Scenario):
        return (
            f"backend 'mjx' covers the model-constant scenarios on {supported}; {scenario.name} "
            "is a force scenario: use backend='native'"
        )
    base = scenario.base_env_id
    if base in MJX_FAMILIES:
        return None
    why = NOT_ON_MJX.get(base, "its family is not restated in JAX")
    return (
        f"backend 'mjx' covers scenarios on {supported}; {scenario.name} is built on {base} "
        f"({why}): use backend='native'"
    )


def check_supported(scenario: Any) -> None:
    """One line if ``scenario`` cannot run on ``mjx`` or mujoco-mjx is not installed."""
    reason = unsupported_reason(scenario)
    if reason is not None:
        raise M2TD3Error(reason)
    load_mjx()


def check_vector_settings(workers: int, render_mode: str | None) -> None:
    """The vector env's settings that ``mjx`` cannot honour, refused in one line."""
    if workers > 1:
        raise M2TD3Error(
            "backend 'mjx' steps every sub-env in one vmapped program on one device: use workers=1"
        )
    if render_mode is not None:
        raise M2TD3Error(
            "backend 'mjx' keeps the state on the device, not in the MjData a frame is drawn "
            "from: render with backend='native'"
        )


# -- the families in JAX ---------------------------------------------------------------------------
# Each method takes one sub-env's mjx.Data (the batch axis is added by vmap) and restates the
# numpy of native.py's class of the same name, formula for formula.
class JaxFamily:
    displacement: str | None = "qpos_x"  # as native.Family.displacement

    def __init__(self, constants: dict[str, Any], model: mujoco.MjModel, frame_skip: int):
        self.c = constants
        self.dt = model.opt.timestep * frame_skip

    def position(self, d: Any) -> Any:
        """Where the displacement is measured (before and after the step)."""
        _, jnp, _ = load_mjx()
        if self.displacement == "qpos_x":
            return d.qpos[0]
        if self.displacement == "qpos_xy":
            return d.qpos[0:2]
        return jnp.zeros(())

    def observe(self, d: Any) -> Any:
        raise NotImplementedError

    def outcome(self, before: Any, d: Any, action: Any) -> tuple[Any, Any]:
        raise NotImplementedError

    def control_cost(self, action: Any) -> Any:
        _, jnp, _ = load_mjx()
        return self.c["ctrl_cost_weight"] * jnp.sum(jnp.square(action))

    def positions_without(self, d: Any, leading: int) -> Any:
        return d.qpos[leading:] if self.c["exclude_current_positions_from_observation"] else d.qpos


def _within(value: Any, bounds: Sequence[float]) -> Any:
    low, high = bounds
    return (low < value) & (value < high)


class HalfCheetah(JaxFamily):
    def observe(self, d):
        _, jnp, _ = load_mjx()
        return jnp.concatenate((self.positions_without(d, 1), d.qvel))

    def outcome(self, before, d, action):
        _, jnp, _ = load_mjx()
        forward_reward = self.c["forward_reward_weight"] * (d.qpos[0] - before) / self.dt
        return forward_reward - self.control_cost(action), jnp.zeros((), bool)


class Hopper(JaxFamily):
    def observe(self, d):
        _, jnp, _ = load_mjx()
        return jnp.concatenate((self.positions_without(d, 1), jnp.clip(d.qvel, -10, 10)))

    def is_healthy(self, d):
        _, jnp, _ = load_mjx()
        state = jnp.concatenate((d.qpos, d.qvel))[2:]
        healthy_state = jnp.all(_within(state, self.c["healthy_state_range"]))
        healthy_z = _within(d.qpos[1], self.c["healthy_z_range"])
        healthy_angle = _within(d.qpos[2], self.c["healthy_angle_range"])
        return healthy_state & healthy_z & healthy_angle

    def outcome(self, before, d, action):
        healthy = self.is_healthy(d)
        forward_reward = self.c["forward_reward_weight"] * (d.qpos[0] - before) / self.dt
        rewards = forward_reward + healthy * self.c["healthy_reward"]
        terminated = ~healthy & bool(self.c["terminate_when_unhealthy"])
        return rewards - self.control_cost(action), terminated


class Walker2d(Hopper):
    def is_healthy(self, d):
        healthy_z = _within(d.qpos[1], self.c["healthy_z_range"])
        healthy_angle = _within(d.qpos[2], self.c["healthy_angle_range"])
        return healthy_z & healthy_angle


class Swimmer(JaxFamily):
    displacement = "qpos_xy"

    def observe(self, d):
        _, jnp, _ = load_mjx()
        return jnp.concatenate((self.positions_without(d, 2), d.qvel))

    def outcome(self, before, d, action):
        _, jnp, _ = load_mjx()
        x_velocity = ((d.qpos[0:2] - before) / self.dt)[0]
        reward = self.c["forward_reward_weight"] * x_velocity - self.control_cost(action)
        return reward, jnp.zeros((), bool)


class InvertedPendulum(JaxFamily):
    displacement = None

    def observe(self, d):
        _, jnp, _ = load_mjx()
        return jnp.concatenate((d.qpos, d.qvel))

    def outcome(self, before, d, action):
        _, jnp, _ = load_mjx()
        observation = self.observe(d)
        terminated = ~jnp.all(jnp.isfinite(observation)) | (jnp.abs(observation[1]) > 0.2)
        return (~terminated).astype(jnp.float32), terminated


JAX_FAMILIES: dict[str, type[JaxFamily]] = {
    "half_cheetah": HalfCheetah,
    "hopper": Hopper,
    "inverted_pendulum": InvertedPendulum,
    "swimmer": Swimmer,
    "walker2d": Walker2d,
}


# -- ω and start states, in numpy ------------------------------------------------------------------
def fields_of_models(models: Sequence[mujoco.MjModel]) -> Fields:
    """The ω fields of each sub-env's model, stacked: ``{name: (n, ...)}`` float64."""
    return {name: np.stack([getattr(m, name) for m in models]) for name in OMEGA_FIELDS}


def fields_of_omegas(scenario: Scenario, omegas: Sequence[np.ndarray | None]) -> Fields:
    """The ω fields of one model per ω (None: the model file's own values, the reference),
    written by the scenario's own :class:`~m2td3.scenarios.model_fields.ModelField` writers, as
    :class:`~m2td3.scenarios.env.UncertainEnv` writes them."""
    base = scenario.make_base()
    try:
        model = cast("MujocoEnv", base.unwrapped).model
        writers = resolve_parameters(model, scenario.parameters)
        unknown = {w.kind for w in writers} - {"mass", "friction"}
        if unknown:  # a writer of another field would need that field batched too
            raise M2TD3Error(f"backend 'mjx' does not batch parameters of kind {sorted(unknown)}")
        file_values = [w.read_all() for w in writers]
        rows = {name: np.empty((len(omegas), *getattr(model, name).shape)) for name in OMEGA_FIELDS}
        checked: dict[bytes, np.ndarray] = {}
        for i, omega in enumerate(omegas):
            for writer, values in zip(writers, file_values):
                writer.write_all(values)
            if omega is not None:
                key = np.asarray(omega, np.float64).tobytes()
                if key not in checked:
                    checked[key] = scenario.uncertainty_set.validate(omega)
                for writer, value in zip(writers, checked[key]):
                    writer.write(value)
            for name in OMEGA_FIELDS:
                rows[name][i] = getattr(model, name)
    finally:
        base.close()
    return rows


# -- the compiled physics --------------------------------------------------------------------------
class MjxPhysics:
    """One scenario's model on the device and its pure, batched functions (no Python state):
    :meth:`start` and :meth:`step` take and return device arrays, so they can be jitted alone
    (:class:`MjxDynamics`) or inside a larger program (the jitted grid evaluation,
    :mod:`m2td3.evaluation.mjx_grid`)."""

    def __init__(self, scenario: Scenario, base: gym.Env):
        check_supported(scenario)
        jax, _, mjx = load_mjx()
        env = cast("MujocoEnv", base.unwrapped)
        self.mj_model: mujoco.MjModel = env.model
        self.frame_skip = int(env.frame_skip)
        constants = native.env_constants(scenario.base_env_id, scenario.base_kwargs)
        family = JAX_FAMILIES[MJX_FAMILIES[scenario.base_env_id]]
        self.family = family(constants, self.mj_model, self.frame_skip)
        self.model = mjx.put_model(self.mj_model, impl="jax")
        self.template = mjx.make_data(self.model, impl="jax")
        obs_shape = env.observation_space.shape
        assert obs_shape is not None  # a MuJoCo env's Box
        self.obs_dim = int(np.prod(obs_shape))
        self.action_dim = int(self.mj_model.nu)
        self._jax = jax

    def device_fields(self, fields: Fields) -> Fields:
        _, jnp, _ = load_mjx()
        return {name: jnp.asarray(fields[name], jnp.float32) for name in OMEGA_FIELDS}

    def _row_model(self, row_fields: Fields) -> Any:
        return self.model.replace(**row_fields)

    def start(self, qpos: Any, qvel: Any) -> tuple[Any, Any]:
        """Fresh data at the start states ``qpos``, ``qvel`` (n rows each): (data, obs)."""
        jax, jnp, _ = load_mjx()

        def one(q, v):
            data = self.template.replace(qpos=q.astype(jnp.float32), qvel=v.astype(jnp.float32))
            return data, self.family.observe(data)

        return jax.vmap(one)(qpos, qvel)

    def step(self, fields: Fields, data: Any, actions: Any, active: Any) -> tuple[Any, ...]:
        """One env step of the rows where ``active``; the others keep their data.
        (data, obs, reward, terminated), rows of the inactive ones unspecified but finite."""
        jax, jnp, mjx = load_mjx()
        family, skip = self.family, self.frame_skip

        def one(row_fields, d, action, on):
            model = self._row_model(row_fields)
            before = family.position(d)
            stepped = d.replace(ctrl=action.astype(jnp.float32))
            stepped = jax.lax.fori_loop(0, skip, lambda _, x: mjx.step(model, x), stepped)
            reward, terminated = family.outcome(before, stepped, action)
            kept = jax.tree.map(lambda new, old: jnp.where(on, new, old), stepped, d)
            return kept, family.observe(stepped), reward.astype(jnp.float32), terminated

        return jax.vmap(one)(fields, data, actions, active)


def make_physics(scenario: Scenario) -> MjxPhysics:
    base = scenario.make_base()
    try:
        return MjxPhysics(scenario, base)
    finally:
        base.close()


# -- the vector env's side -------------------------------------------------------------------------
class MjxDynamics:
    """Reset and step of a vector env's sub-envs on MJX, with :class:`native.NativeDynamics`'s
    interface (``reset(indices, seeds)``, ``step(indices, actions)``), so
    :class:`~m2td3.scenarios.vector.LocalEnvs` drives either. The whole batch is stepped by one
    compiled program; rows not in ``indices`` keep their state."""

    def __init__(self, scenario: Scenario, models: Sequence[mujoco.MjModel], base: gym.Env):
        jax, jnp, _ = load_mjx()
        self.models = list(models)
        self.physics = MjxPhysics(scenario, base)
        self.starts = native.StartStates.of(
            scenario.base_env_id, scenario.base_kwargs, base, len(models)
        )
        n = len(self.models)
        self._host_fields = fields_of_models(self.models)
        self.fields = self.physics.device_fields(self._host_fields)
        template = self.physics.template
        self.data = jax.tree.map(lambda x: jnp.broadcast_to(x, (n, *x.shape)), template)
        self._start = jax.jit(self._start_rows)
        self._step = jax.jit(self.physics.step)

    def _start_rows(self, data, mask, qpos, qvel):
        jax, jnp, _ = load_mjx()
        fresh, obs = self.physics.start(qpos, qvel)
        merged = jax.tree.map(
            lambda new, old: jnp.where(mask.reshape((-1,) + (1,) * (new.ndim - 1)), new, old),
            fresh,
            data,
        )
        return merged, obs

    def _sync_fields(self) -> None:
        """The ω fields as the sub-envs' models hold them now (reset and ``set_omega`` write
        there); sent to the device only when they changed."""
        now = fields_of_models(self.models)
        if any(not np.array_equal(now[k], self._host_fields[k]) for k in OMEGA_FIELDS):
            self._host_fields = now
            self.fields = self.physics.device_fields(now)

    def _mask(self, indices: Sequence[int]) -> np.ndarray:
        mask = np.zeros(len(self.models), bool)
        mask[list(indices)] = True
        return mask

    def reset(self, indices: Sequence[int], seeds: Sequence[int | None]) -> np.ndarray:
        where = list(indices)
        qpos_rows, qvel_rows = self.starts.draw(where, seeds)
        n = len(self.models)
        qpos = np.zeros((n, qpos_rows.shape[1]))
        qvel = np.zeros((n, qvel_rows.shape[1]))
        qpos[where], qvel[where] = qpos_rows, qvel_rows
        self.data, obs = self._start(self.data, self._mask(where), qpos, qvel)
        return np.asarray(obs, np.float64)[where]

    def step(
        self,
        indices: Sequence[int],
        actions: np.ndarray,
        before_step: Callable[[int], None] | None = None,
        after_step: Callable[[int], None] | None = None,
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        if before_step is not None or after_step is not None:  # a force env's push
            raise M2TD3Error("backend 'mjx' does not cover the force envs")
        self._sync_fields()
        where = list(indices)
        full = np.zeros((len(self.models), self.physics.action_dim), np.float32)
        full[where] = actions
        self.data, obs, reward, terminated = self._step(
            self.fields, self.data, full, self._mask(where)
        )
        return (
            np.asarray(obs, np.float64)[where],
            np.asarray(reward, np.float64)[where],
            np.asarray(terminated, bool)[where],
        )


def make_dynamics(scenario: Any, envs: Sequence[Any]) -> MjxDynamics:
    """The ``mjx`` backend's dynamics over the scenario envs ``envs`` (their models hold each
    sub-env's ω; the state lives on the device)."""
    assert isinstance(scenario, Scenario)  # the registry refuses a force scenario on mjx
    return MjxDynamics(scenario, [env.model for env in envs], envs[0].base)
