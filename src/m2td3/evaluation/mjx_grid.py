"""The grid evaluation on the ``mjx`` backend: a whole wave of episodes, the policy and the
physics, in one compiled loop (docs/evaluation.md's protocol, docs/scenarios.md's backend).

The episodes are those of :func:`m2td3.evaluation.grid.evaluate_policy`: every (grid point ×
episode) and the reference-parameter episodes, each with its seed from
``rollout_seed(seed, point, episode)``, so each starts from the native backend's start state
(drawn in numpy the same way, :class:`~m2td3.scenarios.native.StartStates`) under the same
ω fields (:func:`~m2td3.scenarios.mjx_backend.fields_of_omegas`). A wave of ``wave_size``
episodes is one call of one jitted program: the actor (a Flax module's ``apply`` and its
parameters) on the wave's observations, one vmapped MJX step, the returns summed, in a
``lax.while_loop`` that stops when every episode of the wave has ended or at the time limit, no
Python between steps. The last wave is padded to the same shape (padding rows never step), so
one program serves every wave and the returns do not depend on how many waves there are.

The returns are not those of the native backend bit for bit (float32, another solver
implementation): docs/scenarios.md says what may be compared. The result is marked
``meta["backend"] = "mjx"``.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

from m2td3.errors import M2TD3Error, NonFinite
from m2td3.evaluation.cost import check_grid_size
from m2td3.evaluation.engine import check_wave_size
from m2td3.evaluation.grid import episode_plan, full_grid
from m2td3.run_folder.grid import GridEvaluation
from m2td3.scenarios import MAX_EPISODE_STEPS, Scenario, get_scenario
from m2td3.scenarios.mjx_backend import (
    MjxPhysics,
    check_supported,
    fields_of_omegas,
    load_mjx,
    make_physics,
)
from m2td3.scenarios.native import StartStates
from m2td3.scenarios.protocol import PAPER

#: Episodes per compiled call when none is given: large enough to fill an accelerator (a GPU
#: runs thousands of MJX envs at about the cost of one), small enough for its memory.
DEFAULT_MJX_WAVE = 4096

ApplyFn = Callable[[Any, Any], Any]  # (params, obs batch) -> action batch, traceable by JAX

_PROGRAMS: dict[tuple[Any, ...], tuple[MjxPhysics, Callable]] = {}


def _wave_program(physics: MjxPhysics, apply_fn: ApplyFn, max_steps: int) -> Callable:
    """``run(params, fields, qpos, qvel, live) -> (returns, lengths, finite)``, jitted."""
    jax, jnp, _ = load_mjx()

    def run(params, fields, qpos, qvel, live):
        data, obs = physics.start(qpos, qvel)
        n = live.shape[0]
        zeros = jnp.zeros(n, jnp.float32)
        # carry: step, data, obs, active, return (Kahan sum: 1,000 float32 rewards), its
        # compensation, length, whether every action so far was finite
        carry = (0, data, obs, live, zeros, zeros, jnp.zeros(n, jnp.int32), jnp.array(True))

        def going(c):
            return (c[0] < max_steps) & jnp.any(c[3])

        def step(c):
            t, data, obs, active, total, compensation, length, finite = c
            actions = apply_fn(params, obs)
            finite = finite & jnp.all(jnp.isfinite(actions) | ~active[:, None])
            data, next_obs, reward, terminated = physics.step(fields, data, actions, active)
            term = jnp.where(active, reward, 0.0) - compensation
            new_total = total + term
            compensation = (new_total - total) - term
            length = length + active.astype(jnp.int32)
            obs = jnp.where(active[:, None], next_obs, obs)
            return t + 1, data, obs, active & ~terminated, new_total, compensation, length, finite

        _, _, _, _, total, _, length, finite = jax.lax.while_loop(going, step, carry)
        return total, length, finite

    return jax.jit(run)


def _program(info: Scenario, actor: Any, max_steps: int) -> tuple[MjxPhysics, Callable]:
    """The scenario's physics and wave program, made once per (scenario, actor, time limit):
    jit caches compiled forms per function, so evaluating many checkpoints of one actor
    compiles once. A Flax module is keyed by value (two equal modules share a program)."""
    key = (info, actor, max_steps)
    try:
        found = _PROGRAMS.get(key)
        cacheable = True
    except TypeError:  # an unhashable actor: built afresh
        found, cacheable = None, False
    if found is None:
        physics = make_physics(info)
        found = (physics, _wave_program(physics, getattr(actor, "apply", actor), max_steps))
        if cacheable:
            _PROGRAMS[key] = found
    return found


def check_mjx_wave_size(wave_size: Any) -> int:
    return check_wave_size(wave_size, DEFAULT_MJX_WAVE, "episodes per compiled call")


def run_episodes_mjx(
    actor: Any,
    params: Any,
    info: Scenario,
    omegas: Sequence[np.ndarray | None],
    seeds: Sequence[int],
    wave_size: int | None = None,
    max_episode_steps: int = MAX_EPISODE_STEPS,
) -> tuple[np.ndarray, np.ndarray]:
    """Undiscounted return and length of one deterministic episode per (ω, seed) pair, on MJX.

    ``actor``: a Flax module (its ``apply`` is used) or a function ``(params, obs) -> action``
    that JAX can trace; ``params`` its parameters."""
    check_supported(info)
    n = len(omegas)
    if n == 0:
        return np.zeros(0), np.zeros(0, np.int64)
    wave = min(check_mjx_wave_size(wave_size), n)
    physics, program = _program(info, actor, int(max_episode_steps))
    base = info.make_base()
    try:
        starts = StartStates.of(info.base_env_id, info.base_kwargs, base, n)
    finally:
        base.close()
    qpos, qvel = starts.draw(range(n), list(seeds))
    fields = fields_of_omegas(info, omegas)
    returns, lengths = np.zeros(n), np.zeros(n, np.int64)
    for start in range(0, n, wave):
        rows = np.arange(start, min(n, start + wave))
        padded = np.concatenate([rows, np.full(wave - len(rows), rows[0])])  # never stepped
        live = np.arange(wave) < len(rows)
        wave_fields = physics.device_fields({k: v[padded] for k, v in fields.items()})
        total, length, finite = program(params, wave_fields, qpos[padded], qvel[padded], live)
        if not bool(finite):
            raise NonFinite("the policy produced a non-finite action")
        returns[rows] = np.asarray(total, np.float64)[: len(rows)]
        lengths[rows] = np.asarray(length)[: len(rows)]
    return returns, lengths


def evaluate_policy_mjx(
    actor: Any,
    params: Any,
    scenario: str | Scenario,
    points_per_dim: int = PAPER.points_per_dim,
    episodes: int = PAPER.episodes,
    seed: int = PAPER.seed,
    wave_size: int | None = None,
) -> GridEvaluation:
    """:func:`m2td3.evaluation.grid.evaluate_policy` on the ``mjx`` backend, for a JAX policy:
    ``actor`` a Flax module (or a traceable ``(params, obs) -> action``) and its ``params``.
    The same episodes and seeds, the same :class:`GridEvaluation`, marked
    ``meta["backend"] = "mjx"``; ``wave_size`` episodes per compiled call (``None``:
    :data:`DEFAULT_MJX_WAVE`)."""
    info = get_scenario(scenario)
    check_supported(info)
    assert isinstance(info, Scenario)  # check_supported refuses a force scenario
    if int(episodes) != episodes or episodes < 1:
        raise M2TD3Error(f"episodes must be an integer >= 1, got {episodes}")
    check_grid_size(info, points_per_dim, episodes)
    check_mjx_wave_size(wave_size)
    grid = info.uncertainty_set.grid(points_per_dim)
    omegas, seeds = episode_plan(grid, episodes, seed)
    returns, lengths = run_episodes_mjx(actor, params, info, omegas, seeds, wave_size)
    return full_grid(info, grid, returns, lengths, points_per_dim, seed, meta={"backend": "mjx"})
