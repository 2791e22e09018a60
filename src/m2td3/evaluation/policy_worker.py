"""One evaluation worker process, ``m2td3.evaluation.policy_worker``: it rebuilds the
policy from its ``worker_spec`` and runs the waves of episodes it is sent (the protocol is
described in :mod:`m2td3.evaluation.policy_workers`, the parent's side). Its own module, so that
the parent's side imports nothing of the policies it ships."""

from __future__ import annotations

import json
import os
import signal
import sys
from collections.abc import Callable
from typing import Any

import numpy as np

import m2td3.children as children
from m2td3.errors import M2TD3Error, NamesOptions
from m2td3.evaluation.engine import lockstep
from m2td3.evaluation.episodes import Episodes, Waves
from m2td3.scenarios.vector import OmegaVectorEnv, scenario_from_json, write_array


def rebuild_policy(spec: dict[str, Any]) -> Callable[[np.ndarray], np.ndarray]:
    """The policy a ``worker_spec`` describes, checked to be the very one the parent holds."""
    if spec.get("kind") == "run":
        from m2td3.run_folder import load_policy

        loaded = load_policy(spec["run"], int(spec["step"]))
        act: Callable[[np.ndarray], np.ndarray] = loaded
        digest = loaded.sha256
    elif spec.get("kind") == "external":
        from m2td3.evaluation.external import load_external_policy

        step = spec.get("step")  # the checkpoint of a factory with a step parameter
        act, digest = load_external_policy(
            spec["spec"], spec["scenario"], bool(spec["clip_actions"]), int(spec["train_seed"]),
            None if step is None else int(step),
        )  # fmt: skip
    else:
        raise M2TD3Error(f"unknown policy kind in a worker spec: {spec.get('kind')!r}")
    if digest != spec["sha256"]:
        raise M2TD3Error(
            f"the policy {spec.get('spec') or spec.get('run')} changed while it was evaluated "
            "(its SHA-256 differs in a worker); evaluate it again"
        )
    return act


def _reply(sink: Any, message: dict[str, Any], *arrays: np.ndarray) -> None:
    """One answer to the parent; a parent that is gone (killed while this worker loaded or ran a
    wave: its end of the pipe is closed) ends this worker quietly, without a traceback."""
    try:
        sink.write((json.dumps(message) + "\n").encode())
        for array in arrays:
            write_array(sink, array)
        sink.flush()
    except BrokenPipeError:
        children.parent_gone()


def _describe(error: BaseException) -> dict[str, Any]:
    """The error as the parent re-raises it: one line; a message naming options keeps its
    template, so the parent's door words them (a flag on the command line)."""
    if isinstance(error, NamesOptions):
        values = {name: str(value) for name, value in error.values.items()}
        return {"error": str(error), "template": error.template, "values": values}
    if isinstance(error, M2TD3Error):
        return {"error": str(error)}
    return {"error": f"{type(error).__name__}: {error}".splitlines()[0]}


def worker_main() -> None:
    """One worker: rebuild the policy, then run the waves it is sent (see the module doc)."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the parent stops us by closing the pipe
    sink = os.fdopen(os.dup(1), "wb")  # the protocol's own copy of stdout
    os.dup2(2, 1)  # anything the policy prints goes to stderr, never into the protocol
    sys.stdout = sys.stderr
    source = sys.stdin.buffer
    line = source.readline()
    if not line:
        return  # the parent stopped before it sent the setup
    setup = json.loads(line)
    try:
        if setup["policy"].get("kind") == "run":  # a JAX actor, called from this thread only
            import jax

            # Synchronous calls: async dispatch runs each call on a second thread, whose
            # hand-offs cost ~40 µs of CPU a 64-row call, taken from the other worker's core.
            jax.config.update("jax_cpu_enable_async_dispatch", False)
        info = scenario_from_json(setup["scenario"])
        act = rebuild_policy(setup["policy"])
    except BaseException as error:  # reported to the parent in one line
        _reply(sink, _describe(error))
        return
    _reply(sink, {"ok": True})
    envs: OmegaVectorEnv | None = None  # kept across waves: built from the model files once
    try:
        while line := source.readline():
            wave = json.loads(line)
            omegas = [None if w is None else np.asarray(w, np.float64) for w in wave["omegas"]]
            try:
                if envs is None or envs.num_envs < len(omegas):  # the first wave is the largest
                    if envs is not None:
                        envs.close()
                    envs = OmegaVectorEnv(len(omegas), info, backend=setup["backend"])
                episodes = Episodes(
                    omegas, wave["seeds"], np.asarray(wave["rows"], np.int64), setup["block"]
                )
                waves = Waves(1, len(omegas), setup["backend"])
                returns, lengths = lockstep(act, info, episodes, waves, None, envs)
            except Exception as error:  # reported to the parent in one line
                _reply(sink, _describe(error))
                if envs is not None:  # episodes stopped midway: the next wave starts afresh
                    envs.close()
                    envs = None
                continue
            _reply(sink, {"ok": True}, returns.astype(np.float64), lengths.astype(np.int64))
    except EOFError:
        pass  # the parent stopped in the middle (an error or an interrupt)
    finally:
        if envs is not None:
            envs.close()


if __name__ == "__main__":
    worker_main()
