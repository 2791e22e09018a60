"""Grid episodes with the policy inside each worker process: no lockstep across workers.

The lockstep engine (:func:`m2td3.evaluation.engine.lockstep`) calls the policy in the main
process at every step while the workers wait, then waits for the slower worker. Here each
worker process (``m2td3.evaluation.policy_worker``) rebuilds the policy once from its
``worker_spec`` (a run's verified checkpoint, or an external ``MODULE:ATTR`` with the same
digest) and runs whole waves of episodes on its own sub-envs; the main process only hands out
waves, as each worker finishes its last, and collects the returns.

The returns are the lockstep engine's, bit for bit: a worker runs a wave with
:func:`~m2td3.evaluation.engine.lockstep` at the wave's rows in the whole request, so every
episode sits at the row of the policy block it has when the whole request runs in one process
(``POLICY_BLOCK``), and every sub-env is reset from (seed, point, episode) alone.

Protocol on the worker's stdin/stdout (no pickle; the worker's own prints go to stderr): one JSON
line with the scenario, backend, block size and policy spec, answered by ``{"ok": true}`` or
``{"error": …}``; then one JSON line per wave (its episodes' rows in the request, seeds and
ω), answered by a JSON line and, on success, the returns and lengths as ``.npy`` records. EOF
on stdin ends a worker; Ctrl-C is the parent's to handle (it kills its workers). The workers are
started by :func:`m2td3.children.start`: one thread each, no working folder on their
``sys.path``, and each dies as soon as its parent does, in the middle of a wave too.
"""

from __future__ import annotations

import json
import selectors
import subprocess
from collections.abc import Callable
from typing import Any

import numpy as np

import m2td3.children as children
from m2td3.errors import M2TD3Error, NamesOptions
from m2td3.evaluation.episodes import Episodes, Waves
from m2td3.scenarios import Scenario
from m2td3.scenarios.force import ForceScenario
from m2td3.scenarios.vector import read_array, scenario_to_json


def _omega_to_json(omega: np.ndarray | None) -> list[float] | None:
    return None if omega is None else np.asarray(omega, np.float64).tolist()


class PolicyWorker:
    """The parent's handle on one worker process."""

    def __init__(self, setup: dict[str, Any]):
        self.proc = children.start(
            "m2td3.evaluation.policy_worker", stdin=subprocess.PIPE, stdout=subprocess.PIPE
        )
        self.stdin, self.stdout = children.piped(self.proc)
        self.wave: tuple[int, int] | None = None  # (offset, size) of the wave it is running
        self._send(setup)

    def _died(self, error: object) -> M2TD3Error:
        return M2TD3Error(f"an evaluation worker died (exit code {self.proc.poll()}): {error}")

    def _send(self, message: dict[str, Any]) -> None:
        try:
            self.stdin.write((json.dumps(message) + "\n").encode())
            self.stdin.flush()
        except OSError as error:
            raise self._died(error) from None

    def answer(self) -> tuple[dict[str, Any], list[np.ndarray]]:
        """The worker's next answer: its JSON line and, when it succeeded, its arrays."""
        line = self.stdout.readline()
        if not line:
            raise self._died("no answer")
        try:
            message = json.loads(line)
        except ValueError as error:
            raise self._died(error) from None
        if "template" in message:  # a message naming options, worded by the door
            raise NamesOptions(message["template"], **message["values"])
        if "error" in message:
            raise M2TD3Error(message["error"])
        arrays = []
        if self.wave is not None:
            try:
                arrays = [read_array(self.stdout), read_array(self.stdout)]
            except (ValueError, EOFError, OSError) as error:
                raise self._died(error) from None
        return message, arrays

    def start(self, offset: int, wave: Episodes) -> None:
        self.wave = (offset, len(wave))
        self._send(
            {
                "rows": [int(r) for r in wave.rows],
                "seeds": [int(s) for s in wave.seeds],
                "omegas": [_omega_to_json(w) for w in wave.omegas],
            }
        )

    def close(self, kill: bool = False) -> None:
        children.end(self.proc, "kill" if kill else "eof")  # EOF on its stdin ends it


class WorkerPool:
    """Worker processes for one policy on one scenario, backend and policy block, started when
    first needed and kept for several requests (the rounds of an adaptive evaluation), so that
    each worker rebuilds the policy once. A request that fails, or an interrupt, kills them all;
    :meth:`close` (or leaving the ``with`` block) ends them."""

    def __init__(
        self,
        spec: dict[str, Any],
        info: Scenario | ForceScenario,
        workers: int,
        backend: str | None,
        block: int,
    ):
        self.setup = {
            "scenario": scenario_to_json(info),
            "backend": backend,
            "block": block,
            "policy": spec,
        }
        self.workers = workers
        self.started: list[PolicyWorker] = []

    def __enter__(self) -> WorkerPool:
        return self

    def __exit__(self, kind: object, *_: object) -> None:
        self.close(kill=kind is not None)

    def close(self, kill: bool = False) -> None:
        for worker in self.started:
            worker.close(kill=kill)
        self.started = []

    def _ready(self, count: int) -> list[PolicyWorker]:
        """``count`` workers (all the pool's, if it has fewer), each with its policy rebuilt (or
        one line saying why not)."""
        fresh = []
        while len(self.started) < min(count, self.workers):  # all started, then all answer
            fresh.append(PolicyWorker(self.setup))
            self.started.append(fresh[-1])
        for worker in fresh:
            worker.answer()
        return self.started[: max(count, 0)]

    def run(
        self,
        episodes: Episodes,
        progress: Callable[[int, int], None] | None,
        wave_size: int,
    ) -> tuple[np.ndarray, np.ndarray]:
        """The episodes in waves of ``wave_size`` contiguous episodes, each wave run by whichever
        worker is free; returns and lengths as the lockstep engine gives them."""
        n = len(episodes)
        waves = [(start, min(n, start + wave_size)) for start in range(0, n, wave_size)]
        returns, lengths = np.zeros(n), np.zeros(n, np.int64)
        selector = selectors.DefaultSelector()
        finished, pending = 0, list(reversed(waves))
        clean = False
        try:
            for worker in self._ready(len(waves)):
                start, end = pending.pop()
                worker.start(start, episodes.part(start, end))
                selector.register(worker.stdout, selectors.EVENT_READ, worker)
            while finished < n:
                for key, _ in selector.select():
                    worker = key.data
                    _, (wave_returns, wave_lengths) = worker.answer()
                    start, size = worker.wave
                    returns[start : start + size] = wave_returns
                    lengths[start : start + size] = wave_lengths
                    finished += size
                    if progress:
                        progress(finished, n)
                    if pending:
                        start, end = pending.pop()
                        worker.start(start, episodes.part(start, end))
                    else:
                        worker.wave = None
                        selector.unregister(worker.stdout)
            clean = True
        finally:
            selector.close()
            if not clean:  # an error or an interrupt: no worker is left behind
                self.close(kill=True)
        return returns, lengths


def run_in_workers(
    spec: dict[str, Any] | None,
    info: Scenario | ForceScenario,
    episodes: Episodes,
    waves: Waves,
    progress: Callable[[int, int], None] | None,
    pool: WorkerPool | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """The episodes on ``pool``'s workers, or on a pool of ``waves.workers`` made for them."""
    if pool is not None:  # it holds its policy already
        return pool.run(episodes, progress, waves.wave_size)
    assert spec is not None, "workers of their own rebuild the policy from its worker_spec"
    with WorkerPool(spec, info, waves.workers, waves.backend, episodes.block) as own:
        return own.run(episodes, progress, waves.wave_size)
