"""Raw MuJoCo stepping of N resident models on this machine, four ways (issue 19):

    python benchmarks/stepping_strategies.py [--scenario HalfCheetah-2] [--models 64]
        [--seconds 5] [--threads 2]

- ``loop``: one process, a Python loop of ``mj_step(model, data, nstep=frame_skip)`` over the
  models (what the native backend does per sub-env);
- ``threads``: the same loop split over ``--threads`` Python threads (``mj_step`` releases the
  GIL);
- ``rollout``: ``mujoco.rollout`` over the list of models with one ``MjData`` per thread (C
  threads), one call per env step, state in and out, warm start carried;
- ``processes``: ``--threads`` processes, each looping over its share of the models.

Only the physics is timed (no observation, reward or policy). Env-steps/s of all models together;
the last line is JSON. Run it on an otherwise idle machine.
"""

from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import os
import threading
import time

os.environ.setdefault("OMP_NUM_THREADS", "1")


def _models(scenario: str, count: int):
    from m2td3.scenarios.env import UncertainEnv

    envs = [UncertainEnv(scenario) for _ in range(count)]
    skip = envs[0].base.unwrapped.frame_skip
    for env in envs:
        env.reset(seed=0)
    return envs, skip


def _loop(envs, skip, seconds: float) -> int:
    import mujoco

    steps, start = 0, time.perf_counter()
    while time.perf_counter() - start < seconds:
        for env in envs:
            env.data.ctrl[:] = 0.1
            mujoco.mj_step(env.model, env.data, nstep=skip)
        steps += len(envs)
    return steps


def loop_rate(scenario: str, count: int, seconds: float) -> float:
    envs, skip = _models(scenario, count)
    start = time.perf_counter()
    steps = _loop(envs, skip, seconds)
    return steps / (time.perf_counter() - start)


def thread_rate(scenario: str, count: int, seconds: float, threads: int) -> float:
    envs, skip = _models(scenario, count)
    shares = [envs[i::threads] for i in range(threads)]
    counts = [0] * threads

    def work(i: int) -> None:
        counts[i] = _loop(shares[i], skip, seconds)

    pool = [threading.Thread(target=work, args=(i,)) for i in range(threads)]
    start = time.perf_counter()
    for t in pool:
        t.start()
    for t in pool:
        t.join()
    return sum(counts) / (time.perf_counter() - start)


def rollout_rate(scenario: str, count: int, seconds: float, threads: int) -> float:
    import mujoco
    import numpy as np
    from mujoco import rollout

    envs, skip = _models(scenario, count)
    models = [env.model for env in envs]
    datas = [mujoco.MjData(models[0]) for _ in range(threads)]
    spec = mujoco.mjtState.mjSTATE_FULLPHYSICS
    size = mujoco.mj_stateSize(models[0], spec)
    state = np.zeros((count, size))
    for i, env in enumerate(envs):
        mujoco.mj_getState(env.model, env.data, state[i], spec)
    warm = np.zeros((count, models[0].nv))
    control = np.full((count, skip, models[0].nu), 0.1)
    steps, start = 0, time.perf_counter()
    with rollout.Rollout(nthread=threads) as runner:
        while time.perf_counter() - start < seconds:
            out, _ = runner.rollout(models, datas, state, control, initial_warmstart=warm)
            state = out[:, -1, :]
            steps += count
    return steps / (time.perf_counter() - start)


def _process_worker(scenario: str, count: int, seconds: float, queue) -> None:
    envs, skip = _models(scenario, count)
    start = time.perf_counter()
    steps = _loop(envs, skip, seconds)
    queue.put(steps / (time.perf_counter() - start))


def process_rate(scenario: str, count: int, seconds: float, processes: int) -> float:
    context = mp.get_context("spawn")
    queue = context.Queue()
    procs = [
        context.Process(target=_process_worker, args=(scenario, count // processes, seconds, queue))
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
    parser.add_argument("--models", type=int, default=64)
    parser.add_argument("--seconds", type=float, default=5.0)
    parser.add_argument("--threads", type=int, default=2)
    args = parser.parse_args()
    load = os.getloadavg()
    rates = {
        "loop": loop_rate(args.scenario, args.models, args.seconds),
        "threads": thread_rate(args.scenario, args.models, args.seconds, args.threads),
        "processes": process_rate(args.scenario, args.models, args.seconds, args.threads),
    }
    try:
        rates["rollout"] = rollout_rate(args.scenario, args.models, args.seconds, args.threads)
    except (ImportError, AttributeError, TypeError) as error:  # older mujoco: no Rollout class
        rates["rollout"] = None
        print(f"mujoco.rollout: {error}")
    for name, rate in rates.items():
        print(f"{name:>9}: " + ("n/a" if rate is None else f"{rate:10,.0f} env-steps/s"))
    print(
        json.dumps(
            {
                "benchmark": "stepping_strategies",
                "scenario": args.scenario,
                "models": args.models,
                "threads": args.threads,
                "env_steps_per_second": {
                    k: None if v is None else round(v) for k, v in rates.items()
                },
                "load_average_before": [round(x, 2) for x in load],
                "load_average_after": [round(x, 2) for x in os.getloadavg()],
            }
        )
    )


if __name__ == "__main__":
    main()
