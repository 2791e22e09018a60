"""Lockstep rollouts of many (ω, episode) environments with batched policy calls, in waves.

A policy is only a function ``act(obs_batch) -> action_batch``. Environments are split across
worker processes (``python -m m2td3.evaluation.engine``, one thread each, talking ``.npy`` records
over pipes, so nothing is pickled and a user's script needs no ``__main__`` guard); the main
process gathers every observation, calls the policy on fixed-size blocks of rows, and scatters
the actions.

The episodes are stepped in *waves*: a wave is a slice of ``wave_size`` episodes per worker, run
to their ends (finished ones are no longer stepped) before the next wave starts on the same
environments, re-parameterised with the next ω. A small wave keeps each worker's models and datas
in its cache (issue 13, on an idle 2-core machine: 60-75 µs a step with all 3,030 episodes of a
grid resident, 31 µs cache-hot) and makes only a wave's environments, not the grid's.

Results do not depend on the number of workers or the wave size: each environment is seeded from
(seed, point, episode) alone, a reused environment is reset exactly like a new one, and the policy
always sees blocks of the same shape, ``min(POLICY_BLOCK, n)`` rows, with episode ``i`` at row
``i % block`` whatever else the block holds. This requires only that each action row be computed
from its own observation row (as for any network without cross-batch layers): XLA's bits for a row
may depend on the batch shape and the row's position (both seen on CPU), not on other rows' values.
"""

from __future__ import annotations

import contextlib
import dataclasses
import io
import json
import numbers
import os
import subprocess
import sys
from collections.abc import Callable, Sequence
from typing import Any

import gymnasium as gym
import numpy as np

from m2td3.errors import M2TD3Error
from m2td3.scenarios import Parameter, Scenario, get_scenario

Policy = Callable[[np.ndarray], np.ndarray]
MIN_ENVS_PER_WORKER = 32
#: Rows per policy call (fewer when there are fewer episodes). Part of the results' definition,
#: so a constant, not a tuning knob. 64: a jitted actor's call costs ~70 µs plus ~3 µs a row on
#: this project's 2-core CPU, and from 64 rows on, XLA gave the actor's rows the same bits as in a
#: batch of thousands (smaller shapes use other kernels), so grids keep the all-at-once values.
POLICY_BLOCK = 64
#: Episodes per worker in one wave. 32 fills a 64-row policy block with two workers and keeps a
#: worker's 32 HalfCheetah models and datas within its 2 MiB L2 (bare stepping cost rose from
#: ~48 envs on); measured with ``benchmarks/eval_throughput.py``.
DEFAULT_WAVE_SIZE = 32


def rollout_seed(seed: int, point: int, episode: int) -> int:
    return int(np.random.SeedSequence([seed, point, episode]).generate_state(1)[0])


def check_wave_size(wave_size: Any) -> int:
    """The wave size as an int, or a one-line error naming what is allowed."""
    if wave_size is None:
        return DEFAULT_WAVE_SIZE
    if isinstance(wave_size, bool) or not isinstance(wave_size, numbers.Integral) or wave_size < 1:
        raise M2TD3Error(
            f"wave_size must be an integer >= 1 (episodes per worker in one wave) or None "
            f"(default {DEFAULT_WAVE_SIZE}), got {wave_size!r}"
        )
    return int(wave_size)


class EnvChunk:
    """The environments of one worker (or of the main process), reused wave after wave.

    An environment that ran an episode at some ω keeps that ω, so episodes with ω = ``None``
    (the model's reference value, which may lie outside Ω and so cannot be set back) only ever
    use environments that were never given an ω.
    """

    def __init__(self, scenario: str | Scenario):
        self.gym_id = get_scenario(scenario).gym_id
        self._set_envs: list[gym.Env] = []  # given an ω at some reset
        self._reference_envs: list[gym.Env] = []  # never given an ω
        self.envs: list[gym.Env] = []  # this wave's, in its order
        self.obs = np.zeros((0, 0))
        self.active = np.zeros(0, bool)

    def _take(self, pool: list[gym.Env], count: int) -> list[gym.Env]:
        while len(pool) < count:
            pool.append(gym.make(self.gym_id))
        return pool[:count]

    def start(self, omegas: Sequence[np.ndarray | None], seeds: Sequence[int]) -> np.ndarray:
        """Reset one environment per (ω, seed) for a new wave; returns the first observations."""
        n_reference = sum(w is None for w in omegas)
        set_envs = iter(self._take(self._set_envs, len(omegas) - n_reference))
        reference_envs = iter(self._take(self._reference_envs, n_reference))
        self.envs = [next(reference_envs if w is None else set_envs) for w in omegas]
        first = [
            env.reset(seed=int(s), options=None if w is None else {"omega": w})[0]
            for env, w, s in zip(self.envs, omegas, seeds)
        ]
        self.obs = np.stack(first)
        self.active = np.ones(len(self.envs), bool)
        return self.obs

    def step(self, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        rewards = np.zeros(len(self.envs))
        done = np.zeros(len(self.envs), bool)
        for i in np.flatnonzero(self.active):
            obs, reward, terminated, truncated, _ = self.envs[i].step(actions[i])
            self.obs[i] = obs
            rewards[i] = reward
            if terminated or truncated:
                done[i] = True
                self.active[i] = False
        return self.obs, rewards, done

    def close(self) -> None:
        for env in self._set_envs + self._reference_envs:
            env.close()


# The .npy header of each (dtype, shape) is made and parsed once: numpy's own writer and parser
# cost ~60 µs a message more (measured), about half an environment step, at every lockstep step.
_HEADERS: dict[tuple[str, tuple[int, ...]], bytes] = {}
_PARSED: dict[bytes, tuple[tuple[int, ...], np.dtype]] = {}


def _write_array(stream: Any, array: np.ndarray) -> None:
    """Write one ``.npy`` record (numpy writes straight to a file only if it can seek)."""
    array = np.ascontiguousarray(array)
    key = (array.dtype.str, array.shape)
    header = _HEADERS.get(key)
    if header is None:
        buffer = io.BytesIO()
        np.save(buffer, array, allow_pickle=False)
        header = _HEADERS[key] = buffer.getvalue()[: buffer.tell() - array.nbytes]
    stream.write(header + array.tobytes())


def _read_array(stream: Any) -> np.ndarray:
    """Read one ``.npy`` record from a pipe (numpy's reader wants a seekable file)."""
    prefix = stream.read(8)  # magic string and format version
    if len(prefix) != 8 or not prefix.startswith(np.lib.format.MAGIC_PREFIX):
        raise EOFError("no .npy record")
    size = stream.read(2 if prefix[6] == 1 else 4)
    header = stream.read(int.from_bytes(size, "little"))
    parsed = _PARSED.get(header)
    if parsed is None:
        record = io.BytesIO(prefix + size + header)
        version = np.lib.format.read_magic(record)
        if version == (1, 0):
            shape, fortran, dtype = np.lib.format.read_array_header_1_0(record)
        else:
            shape, fortran, dtype = np.lib.format.read_array_header_2_0(record)
        if dtype.hasobject or fortran:
            raise ValueError("only plain C-ordered arrays are exchanged")
        parsed = _PARSED[header] = (shape, dtype)
    shape, dtype = parsed
    count = int(np.prod(shape)) * dtype.itemsize
    data = stream.read(count)
    if len(data) != count:
        raise EOFError("truncated array")
    return np.frombuffer(data, dtype=dtype).reshape(shape).copy()


def _pack_step(obs: np.ndarray, rewards: np.ndarray, done: np.ndarray) -> np.ndarray:
    """One record per step instead of three: observations, then reward and done columns."""
    return np.column_stack([obs.astype(np.float64), rewards, done.astype(np.float64)])


def _unpack_step(record: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    return record[:, :-2], record[:, -2], record[:, -1] > 0.5


def _scenario_to_json(scenario: Scenario) -> dict[str, Any]:
    return {
        "name": scenario.name,
        "base_env_id": scenario.base_env_id,
        "parameters": [dataclasses.asdict(p) for p in scenario.parameters],
        "base_kwargs": scenario.base_kwargs,
        "note": scenario.note,
    }


def _scenario_from_json(data: dict[str, Any]) -> Scenario:
    parameters = tuple(Parameter(**p) for p in data.pop("parameters"))
    return Scenario(parameters=parameters, **data)


def _worker_main() -> None:
    """A worker process: ``python -m m2td3.evaluation.engine``.

    Protocol on stdin/stdout (no pickle): one JSON line with the scenario; then per wave, one
    JSON line with the wave's ω list and seeds, answered by the first observations; then, while
    any of the wave's episodes runs, an action array answered by one record of observations,
    rewards and done flags (:func:`_pack_step`), all as ``.npy`` records. EOF on stdin ends it.
    """
    source, sink = sys.stdin.buffer, sys.stdout.buffer
    chunk = EnvChunk(_scenario_from_json(json.loads(source.readline())))
    try:
        while line := source.readline():
            wave = json.loads(line)
            omegas = [None if w is None else np.asarray(w) for w in wave["omegas"]]
            _write_array(sink, chunk.start(omegas, wave["seeds"]))
            sink.flush()
            while chunk.active.any():
                _write_array(sink, _pack_step(*chunk.step(_read_array(source))))
                sink.flush()
    except (EOFError, BrokenPipeError):
        pass  # the parent stopped in the middle of a wave (an error or an interrupt)
    finally:
        chunk.close()


class _Worker:
    """The parent's handle on one worker process."""

    def __init__(self, scenario: Scenario):
        env = {
            **os.environ,
            "OMP_NUM_THREADS": "1",
            "MKL_NUM_THREADS": "1",
            "OPENBLAS_NUM_THREADS": "1",
        }
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "m2td3.evaluation.engine"],
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            env=env,
        )
        self._send_line(_scenario_to_json(scenario))

    def _died(self, error: Exception) -> M2TD3Error:
        return M2TD3Error(f"an evaluation worker died (exit code {self.proc.poll()}): {error}")

    def _send_line(self, message: dict[str, Any]) -> None:
        try:
            self.proc.stdin.write((json.dumps(message) + "\n").encode())
            self.proc.stdin.flush()
        except OSError as error:
            raise self._died(error) from None

    def read(self) -> np.ndarray:
        try:
            return _read_array(self.proc.stdout)
        except (ValueError, EOFError, OSError) as error:
            raise self._died(error) from None

    def start(self, omegas: Sequence[np.ndarray | None], seeds: Sequence[int]) -> None:
        """Send a wave; its first observations are then :meth:`read`."""
        self._send_line(
            {
                "seeds": [int(s) for s in seeds],
                "omegas": [None if w is None else np.asarray(w).tolist() for w in omegas],
            }
        )

    def send(self, actions: np.ndarray) -> None:
        try:
            _write_array(self.proc.stdin, actions)
            self.proc.stdin.flush()
        except OSError as error:
            raise self._died(error) from None

    def step(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        return _unpack_step(self.read())

    def close(self) -> None:
        with contextlib.suppress(OSError):
            self.proc.stdin.close()
        try:
            self.proc.wait(timeout=30)
        except subprocess.TimeoutExpired:
            self.proc.kill()


def default_workers() -> int:
    return len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count() or 1


def run_episodes(
    act: Policy,
    scenario: str | Scenario,
    omegas: Sequence[np.ndarray | None],
    seeds: Sequence[int],
    workers: int | None = None,
    progress: Callable[[int, int], None] | None = None,
    wave_size: int | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Undiscounted return and length of one deterministic episode per (ω, seed) pair.

    ``None`` as ω keeps the model's reference value (which may lie outside Ω).
    ``progress(finished, total)`` is called after each lockstep step. ``wave_size`` is the
    number of episodes each worker steps at once (``None``: :data:`DEFAULT_WAVE_SIZE`); it
    changes the speed, never the results.
    """
    wave_size = check_wave_size(wave_size)
    n = len(omegas)
    info = get_scenario(scenario)
    if n == 0:
        return np.zeros(0), np.zeros(0, np.int64)
    if workers is None:  # a process per core, but not for a handful of episodes
        workers = min(default_workers(), max(1, n // MIN_ENVS_PER_WORKER))
    workers = max(1, min(int(workers), n))
    block = min(POLICY_BLOCK, n)
    padded = -(-n // block) * block  # episode i sits at row i of this padded batch, always
    batch_obs: np.ndarray | None = None
    batch_actions: np.ndarray | None = None
    returns, lengths = np.zeros(n), np.zeros(n, np.int64)
    active = np.zeros(n, bool)
    chunks: list[Any] = []
    try:
        if workers == 1:
            chunks.append(EnvChunk(info))
        else:
            chunks.extend(_Worker(info) for _ in range(workers))
        for wave_start in range(0, n, wave_size * workers):
            wave = np.arange(wave_start, min(n, wave_start + wave_size * workers))
            # Strided: each worker gets a mix of points, whose episodes end at different times.
            jobs = [(chunk, wave[w::workers]) for w, chunk in enumerate(chunks)]
            jobs = [(chunk, idx) for chunk, idx in jobs if len(idx)]
            for chunk, idx in jobs:
                chunk.start([omegas[i] for i in idx], [seeds[i] for i in idx])
            for chunk, idx in jobs:
                first = chunk.obs.copy() if workers == 1 else chunk.read()
                if batch_obs is None:  # rows of other waves hold a valid observation too
                    batch_obs = np.repeat(first[:1], padded, axis=0)
                batch_obs[idx] = first
            active[wave] = True
            while active[wave].any():
                for b in np.unique(wave[active[wave]] // block):
                    rows = slice(b * block, (b + 1) * block)
                    actions = np.asarray(act(batch_obs[rows]))
                    if batch_actions is None:
                        batch_actions = np.zeros((padded, *actions.shape[1:]), actions.dtype)
                    batch_actions[rows] = actions
                running = [(chunk, idx) for chunk, idx in jobs if active[idx].any()]
                if workers == 1:
                    results = [chunk.step(batch_actions[idx]) for chunk, idx in running]
                else:
                    for chunk, idx in running:
                        chunk.send(batch_actions[idx])
                    results = [chunk.step() for chunk, _ in running]
                for (_, idx), (chunk_obs, rewards, done) in zip(running, results):
                    batch_obs[idx] = chunk_obs
                    returns[idx] += rewards
                    lengths[idx] += active[idx]
                    active[idx] &= ~done
                if progress:
                    progress(int(wave_start + len(wave) - active[wave].sum()), n)
    finally:
        for chunk in chunks:
            chunk.close()
    return returns, lengths


if __name__ == "__main__":
    _worker_main()
