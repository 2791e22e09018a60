"""Lockstep rollouts of many (ω, episode) environments with one batched policy call per step.

A policy is only a function ``act(obs_batch) -> action_batch``. Environments are split across
worker processes (``python -m m2td3.evaluation.engine``, one thread each, talking ``.npy`` records
over pipes, so nothing is pickled and a user's script needs no ``__main__`` guard); the main
process gathers every observation, calls the policy
once on the whole fixed-size batch, and scatters the actions. Each environment is seeded from
(seed, point, episode) alone, and the policy always sees the same full batch, so the returns do
not depend on the number of workers.
"""

from __future__ import annotations

import contextlib
import dataclasses
import io
import json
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


def rollout_seed(seed: int, point: int, episode: int) -> int:
    return int(np.random.SeedSequence([seed, point, episode]).generate_state(1)[0])


class EnvChunk:
    """A block of environments stepped together; used in workers and in process alike."""

    def __init__(
        self, scenario: str | Scenario, omegas: Sequence[np.ndarray | None], seeds: Sequence[int]
    ):
        gym_id = get_scenario(scenario).gym_id
        self.envs = [gym.make(gym_id) for _ in omegas]
        first = [
            env.reset(seed=int(s), options=None if w is None else {"omega": w})[0]
            for env, w, s in zip(self.envs, omegas, seeds)
        ]
        self.obs = np.stack(first)
        self.active = np.ones(len(self.envs), bool)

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
        for env in self.envs:
            env.close()


def _write_array(stream: Any, array: np.ndarray) -> None:
    buffer = io.BytesIO()  # numpy writes straight to a file only if it can seek
    np.save(buffer, np.ascontiguousarray(array), allow_pickle=False)
    stream.write(buffer.getbuffer())


def _read_array(stream: Any) -> np.ndarray:
    """Read one ``.npy`` record from a pipe (numpy's reader wants a seekable file)."""
    version = np.lib.format.read_magic(stream)
    if version == (1, 0):
        shape, fortran, dtype = np.lib.format.read_array_header_1_0(stream)
    else:
        shape, fortran, dtype = np.lib.format.read_array_header_2_0(stream)
    if dtype.hasobject or fortran:
        raise ValueError("only plain C-ordered arrays are exchanged")
    count = int(np.prod(shape)) * dtype.itemsize
    data = stream.read(count)
    if len(data) != count:
        raise EOFError("truncated array")
    return np.frombuffer(data, dtype=dtype).reshape(shape).copy()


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

    Protocol on stdin/stdout (no pickle): one JSON line with the scenario, ω list and seeds;
    then the worker writes the first observations and, for every action array it reads, the
    observations, rewards and done flags, as ``.npy`` records; EOF on stdin ends it.
    """
    source, sink = sys.stdin.buffer, sys.stdout.buffer
    job = json.loads(source.readline())
    omegas = [None if w is None else np.asarray(w) for w in job["omegas"]]
    chunk = EnvChunk(_scenario_from_json(job["scenario"]), omegas, job["seeds"])
    _write_array(sink, chunk.obs)
    sink.flush()
    while source.peek(1):
        actions = _read_array(source)
        for array in chunk.step(actions):
            _write_array(sink, array)
        sink.flush()
    chunk.close()


class _Worker:
    """The parent's handle on one worker process."""

    def __init__(self, scenario: Scenario, omegas: list, seeds: list):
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
        job = {
            "scenario": _scenario_to_json(scenario),
            "seeds": [int(s) for s in seeds],
            "omegas": [None if w is None else np.asarray(w).tolist() for w in omegas],
        }
        self.proc.stdin.write((json.dumps(job) + "\n").encode())
        self.proc.stdin.flush()

    def read(self) -> np.ndarray:
        try:
            return _read_array(self.proc.stdout)
        except (ValueError, EOFError, OSError) as error:
            raise M2TD3Error(
                f"an evaluation worker died (exit code {self.proc.poll()}): {error}"
            ) from None

    def send(self, actions: np.ndarray) -> None:
        _write_array(self.proc.stdin, actions)
        self.proc.stdin.flush()

    def step(self, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        return self.read(), self.read(), self.read()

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
) -> tuple[np.ndarray, np.ndarray]:
    """Undiscounted return and length of one deterministic episode per (ω, seed) pair.

    ``None`` as ω keeps the model's reference value (which may lie outside Ω).
    ``progress(finished, total)`` is called after each lockstep step.
    """
    n = len(omegas)
    info = get_scenario(scenario)
    if workers is None:  # a process per core, but not for a handful of episodes
        workers = min(default_workers(), max(1, n // MIN_ENVS_PER_WORKER))
    workers = max(1, min(int(workers), n))
    parts = np.array_split(np.arange(n), workers)
    returns, lengths = np.zeros(n), np.zeros(n, np.int64)
    active = np.ones(n, bool)
    chunks: list[Any] = []
    try:
        if workers == 1:
            chunks.append(EnvChunk(info, omegas, seeds))
            obs = chunks[0].obs.copy()
        else:
            for idx in parts:
                chunks.append(_Worker(info, [omegas[i] for i in idx], [seeds[i] for i in idx]))
            obs = np.concatenate([worker.read() for worker in chunks])
        while active.any():
            actions = np.asarray(act(obs))
            if workers == 1:
                results = [chunks[0].step(actions)]
            else:
                for worker, idx in zip(chunks, parts):
                    worker.send(actions[idx])
                results = [worker.step(None) for worker in chunks]
            for idx, (chunk_obs, rewards, done) in zip(parts, results):
                obs[idx] = chunk_obs
                returns[idx] += rewards
                lengths[idx] += active[idx]
                active[idx] &= ~done
            if progress:
                progress(int(n - active.sum()), n)
    finally:
        for chunk in chunks:
            chunk.close()
    return returns, lengths


if __name__ == "__main__":
    _worker_main()
