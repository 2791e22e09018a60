"""Env-steps/s of a grid evaluation next to the raw MuJoCo stepping rate of this machine.

    python benchmarks/eval_throughput.py [--scenario HalfCheetah-2] [--points 10] [--episodes 30]

The policy is an actor network with random weights (the same forward pass as a trained one).
The raw rate steps bare ``mujoco.mj_step`` in one process per core with the scenario's frame skip,
so it is the ceiling for stepping the same environments. The last line is JSON.
"""

from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import os
import platform
import subprocess
import sys
import time

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("XLA_FLAGS", "--xla_cpu_multi_thread_eigen=false")


def _raw_worker(scenario: str, seconds: float, queue) -> None:
    import mujoco

    from m2td3.scenarios.env import UncertainEnv

    env = UncertainEnv(scenario)
    model, data, skip = env.model, env.data, env.base.unwrapped.frame_skip
    steps, start = 0, time.perf_counter()
    while time.perf_counter() - start < seconds:
        for _ in range(100):
            data.ctrl[:] = 0.0
            mujoco.mj_step(model, data, nstep=skip)
        steps += 100
        if data.time > 20:
            mujoco.mj_resetData(model, data)
    queue.put(steps / (time.perf_counter() - start))


def raw_rate(scenario: str, processes: int, seconds: float = 5.0) -> float:
    context = mp.get_context("spawn")
    queue = context.Queue()
    procs = [
        context.Process(target=_raw_worker, args=(scenario, seconds, queue))
        for _ in range(processes)
    ]
    for p in procs:
        p.start()
    rates = [queue.get() for _ in procs]
    for p in procs:
        p.join()
    return sum(rates)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenario", default="HalfCheetah-2")
    parser.add_argument("--points", type=int, default=10)
    parser.add_argument("--episodes", type=int, default=30)
    args = parser.parse_args()

    import jax
    import jax.numpy as jnp
    import numpy as np

    from m2td3.algorithms.networks import Actor
    from m2td3.evaluation.engine import default_workers
    from m2td3.evaluation.grid import evaluate_policy
    from m2td3.scenarios.env import UncertainEnv

    env = UncertainEnv(args.scenario)
    actor = Actor(env.action_space.shape[0], float(env.action_space.high[0]))
    params = actor.init(jax.random.PRNGKey(0), jnp.zeros((1, env.observation_space.shape[0])))
    forward = jax.jit(actor.apply)

    def act(obs):
        return np.asarray(forward(params, np.asarray(obs, np.float32)))

    cores = default_workers()
    start = time.perf_counter()
    result = evaluate_policy(act, args.scenario, args.points, args.episodes)
    elapsed = time.perf_counter() - start
    steps = int(result.lengths.sum() + result.reference_lengths.sum())
    eval_rate = steps / elapsed
    raw = raw_rate(args.scenario, cores)
    commit = subprocess.run(
        ["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True
    ).stdout.strip()
    print(
        f"grid evaluation: {eval_rate:,.0f} env-steps/s ({steps:,} steps in {elapsed:.1f} s); "
        f"raw MuJoCo: {raw:,.0f} steps/s on {cores} cores; ratio {eval_rate / raw:.0%}",
        file=sys.stderr,
    )
    print(
        json.dumps(
            {
                "benchmark": "eval_throughput",
                "scenario": args.scenario,
                "grid_points": len(result.omegas),
                "episodes": args.episodes,
                "eval_env_steps_per_second": round(eval_rate),
                "raw_mujoco_steps_per_second": round(raw),
                "ratio": round(eval_rate / raw, 3),
                "cores": cores,
                "commit": commit,
                "machine": platform.machine(),
            }
        )
    )


if __name__ == "__main__":
    main()
