"""Lockstep rollouts of many (ω, episode) environments with batched policy calls, in waves.

A policy is only a function ``act(obs_batch) -> action_batch``. The environments are one
:class:`~m2td3.scenarios.vector.OmegaVectorEnv` (its sub-envs split across worker processes,
one thread each, when ``workers > 1``); this module only schedules: it gathers every
observation, calls the policy on fixed-size blocks of rows, and steps the vector env.

The episodes are stepped in *waves*: a wave is a slice of ``wave_size`` episodes per worker, run
to their ends (finished sub-envs are no longer stepped: the vector env's autoreset is disabled)
before the next wave resets the same sub-envs with the next ω. A small wave keeps each worker's
models and datas in its caches (issue 13, on an idle 2-core machine: 60-75 µs a step with all
3,030 episodes of a grid resident, 31 µs cache-hot).

Results do not depend on the number of workers, the wave size or the backend: each sub-env is
reset with a seed from (seed, point, episode) alone, a reused sub-env is reset exactly like a new
one (ω ``None``, the model's own reference value, is restored bit for bit), and the policy
always sees blocks of the same shape, ``min(POLICY_BLOCK, n)`` rows, with episode ``i`` at row
``i % block`` whatever else the block holds. This requires only that each action row be computed
from its own observation row (as for any network without cross-batch layers): XLA's bits for a row
may depend on the batch shape and the row's position (both seen on CPU), not on other rows' values.
"""

from __future__ import annotations

import numbers
import os
from collections.abc import Callable, Sequence
from typing import TYPE_CHECKING, Any

import numpy as np

from m2td3.errors import M2TD3Error
from m2td3.evaluation.episodes import Episodes, Waves
from m2td3.scenarios import Scenario
from m2td3.scenarios.force import ForceScenario
from m2td3.scenarios.vector import OmegaVectorEnv, scenario_of

if TYPE_CHECKING:
    from m2td3.evaluation.policy_workers import WorkerPool

Policy = Callable[[np.ndarray], np.ndarray]
MIN_ENVS_PER_WORKER = 32
#: Rows per policy call (fewer when there are fewer episodes). Part of the results' definition,
#: so a constant, not a tuning knob. 64: a jitted actor's call costs ~70 µs plus ~3 µs a row on
#: this project's 2-core CPU, and from 64 rows on, XLA gave the actor's rows the same bits as in a
#: batch of thousands (smaller shapes use other kernels), so grids keep the all-at-once values.
POLICY_BLOCK = 64
#: Episodes per worker in one wave. 64: a wave fills one whole policy block, so a worker that
#: runs its own policy computes no padding rows (at 32 half of each 64-row call was padding), at
#: the price of twice the resident models; on the 2-core CPU of docs/results.md (HalfCheetah-2,
#: two workers) 64 gave 37-39k env-steps/s against 31k at 32 and 37k at 128, measured with
#: ``benchmarks/eval_throughput.py``.
DEFAULT_WAVE_SIZE = 64


def rollout_seed(seed: int, point: int, episode: int) -> int:
    return int(np.random.SeedSequence([seed, point, episode]).generate_state(1)[0])


def check_wave_size(
    wave_size: Any,
    default: int = DEFAULT_WAVE_SIZE,
    meaning: str = "episodes per worker in one wave",
) -> int:
    """The wave size as an int (None: ``default``), or a one-line error naming what is allowed;
    ``meaning`` says what a wave is to the engine that asks."""
    if wave_size is None:
        return default
    if isinstance(wave_size, bool) or not isinstance(wave_size, numbers.Integral) or wave_size < 1:
        raise M2TD3Error(
            f"wave_size must be an integer >= 1 ({meaning}) or None (default {default}), "
            f"got {wave_size!r}"
        )
    return int(wave_size)


def default_workers() -> int:
    return len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count() or 1


def run_episodes(
    act: Policy,
    scenario: str | Scenario | ForceScenario,
    omegas: Sequence[np.ndarray | None],
    seeds: Sequence[int],
    workers: int | None = None,
    progress: Callable[[int, int], None] | None = None,
    wave_size: int | None = None,
    backend: str | None = None,
    rows: Sequence[int] | None = None,
    block: int | None = None,
    pool: WorkerPool | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Undiscounted return and length of one deterministic episode per (ω, seed) pair.

    ``None`` as ω keeps the model's reference value (which may lie outside Ω).
    ``progress(finished, total)`` is called as episodes finish. ``wave_size`` is the number of
    episodes each worker steps at once (``None``: :data:`DEFAULT_WAVE_SIZE`) and ``backend`` the
    vector env's (``None``: the fastest exact one); both change the speed, never the results.

    ``rows`` and ``block`` place these episodes in a larger request (the full grid, of which an
    adaptive evaluation runs a part): episode ``i`` is at row ``rows[i]`` of that request, whose
    policy blocks have ``block`` rows, so it gets the bits it gets there (default: this request
    alone, ``rows = 0..n-1``, ``block = min(POLICY_BLOCK, n)``).

    With more than one worker and a policy that says how to rebuild itself in a worker process
    (a run's checkpoint or an external ``MODULE:ATTR``: ``act.worker_spec``), each worker runs
    whole waves with its own copy of the policy (:mod:`m2td3.evaluation.policy_workers`); any
    other function is called here, the workers stepping their sub-envs in lockstep. ``pool``:
    such workers already started for this policy, scenario, backend and ``block``
    (:func:`worker_pool`), used instead of starting new ones (the rounds of an adaptive
    evaluation); ``workers`` is then the pool's.
    """
    wave_size = check_wave_size(wave_size)
    n = len(omegas)
    info = scenario_of(scenario)
    if n == 0:
        return np.zeros(0), np.zeros(0, np.int64)
    workers = worker_count(workers, n)
    block = min(POLICY_BLOCK, n) if block is None else block
    where = np.arange(n) if rows is None else np.asarray(rows, np.int64)
    episodes, waves = Episodes(omegas, seeds, where, block), Waves(workers, wave_size, backend)
    spec = getattr(act, "worker_spec", None)
    if pool is not None or (workers > 1 and spec is not None):
        from m2td3.evaluation.policy_workers import run_in_workers

        return run_in_workers(spec, info, episodes, waves, progress, pool)
    return lockstep(act, info, episodes, waves, progress)


def worker_count(workers: int | None, episodes: int) -> int:
    """The worker processes for ``episodes`` episodes: ``workers``, or by default one per core
    but not for a handful of episodes; never more than the episodes."""
    if workers is None:
        workers = min(default_workers(), max(1, episodes // MIN_ENVS_PER_WORKER))
    return max(1, min(int(workers), episodes))


def worker_pool(
    act: Policy,
    scenario: str | Scenario | ForceScenario,
    workers: int | None,
    backend: str | None,
    block: int,
    episodes: int,
) -> WorkerPool | None:
    """Workers that keep ``act`` for several requests of at most ``episodes`` episodes on
    blocks of ``block`` rows (use it as a context manager), or None where :func:`run_episodes`
    would not put the policy in workers: one worker, or a function that cannot be rebuilt in
    another process."""
    spec = getattr(act, "worker_spec", None)
    workers = worker_count(workers, episodes)
    if spec is None or workers <= 1:
        return None
    from m2td3.evaluation.policy_workers import WorkerPool

    return WorkerPool(spec, scenario_of(scenario), workers, backend, block)


def lockstep(
    act: Policy,
    info: Scenario | ForceScenario,
    episodes: Episodes,
    waves: Waves,
    progress: Callable[[int, int], None] | None,
    envs: OmegaVectorEnv | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """The episodes on one vector env (its sub-envs over ``workers`` processes), the policy
    called here on blocks of ``block`` rows. Episode ``i`` sits at row ``rows[i] % block`` of
    block ``rows[i] // block`` of the whole request (see :func:`run_episodes`), as it would if
    the whole request ran here, so its bits do not depend on how the request was split.

    ``envs``: a vector env of the caller's to run the waves on (each wave as many episodes per
    worker as it has sub-envs per worker; it is left open), so that one kept across calls is not
    rebuilt from the model files each time; by default one is built here and closed."""
    omegas, seeds, rows, block = episodes.omegas, episodes.seeds, episodes.rows, episodes.block
    workers, wave_size, backend = waves.workers, waves.wave_size, waves.backend
    n = len(omegas)
    own = envs is None
    per_worker = min(wave_size, -(-n // workers)) if envs is None else envs.num_envs // workers
    base = int(rows.min()) - int(rows.min()) % block  # the first block's first row
    padded = -(-(int(rows.max()) + 1 - base) // block) * block
    batch_obs: np.ndarray | None = None
    batch_actions: np.ndarray | None = None
    returns, lengths = np.zeros(n), np.zeros(n, np.int64)
    active = np.zeros(n, bool)
    row = np.asarray(rows, np.int64) - base  # episode i is at row row[i] of the padded batch
    if envs is None:
        envs = OmegaVectorEnv(per_worker * workers, info, backend=backend, workers=workers)
    d = envs.uncertainty_set.dim
    try:
        for wave_start in range(0, n, per_worker * workers):
            wave = np.arange(wave_start, min(n, wave_start + per_worker * workers))
            # Slot p of worker w runs episode wave[w + p·workers]: strided, so each worker gets
            # a mix of points, whose episodes end at different times.
            slot_episode = np.full(envs.num_envs, -1)
            for w in range(workers):
                mine = wave[w::workers]
                slot_episode[w * per_worker : w * per_worker + len(mine)] = mine
            used = slot_episode >= 0
            episode_of = slot_episode[used]
            rows = np.zeros((envs.num_envs, d))
            model = np.zeros(envs.num_envs, bool)
            slot_seeds: list[int | None] = [None] * envs.num_envs
            for slot in np.flatnonzero(used):
                i = slot_episode[slot]
                slot_seeds[slot] = int(seeds[i])
                if omegas[i] is None:
                    model[slot] = True
                else:
                    rows[slot] = omegas[i]
            options: dict[str, Any] = {"reset_mask": used, "model_omega": model}
            if (used & ~model).any():
                options["omega"] = rows  # the rows of model_omega slots are not used
            first, _ = envs.reset(seed=slot_seeds, options=options)
            if batch_obs is None:  # rows of other waves hold a valid observation too
                batch_obs = np.repeat(first[:1], padded, axis=0)
            batch_obs[row[episode_of]] = first[used]
            active[wave] = True
            while active[wave].any():
                for b in np.unique(row[wave[active[wave]]] // block):
                    block_rows = slice(b * block, (b + 1) * block)
                    actions = np.asarray(act(batch_obs[block_rows]))
                    if batch_actions is None:
                        batch_actions = np.zeros((padded, *actions.shape[1:]), actions.dtype)
                    batch_actions[block_rows] = actions
                assert batch_actions is not None  # an active wave has a block to act on
                slot_actions = np.zeros(
                    (envs.num_envs, *batch_actions.shape[1:]), batch_actions.dtype
                )
                slot_actions[used] = batch_actions[row[episode_of]]
                obs, rewards, terminated, truncated, infos = envs.step(slot_actions)
                stepped = infos["stepped"] & used
                ran = slot_episode[stepped]
                batch_obs[row[ran]] = obs[stepped]
                returns[ran] += rewards[stepped]
                lengths[ran] += 1
                active[ran] &= ~(terminated | truncated)[stepped]
                if progress:
                    progress(int(wave_start + len(wave) - active[wave].sum()), n)
    finally:
        if own:
            envs.close()
    return returns, lengths
