"""Env-steps/s of M2TD3 on HalfCheetah-1 with K seeds per process on the default JAX device
(a GPU where one is installed: pip install "m2td3[cuda]") and on the CPU; and of the grid
evaluation's episodes on the mjx backend (pip install "m2td3[mjx]") beside the native one.

    python benchmarks/gpu_throughput.py [--parts train eval] [--ks 1 10 50] [--cpu-ks 1 10] \
        [--steps 3000] [--host-buffer-ks 10 50] [--eval-scenario HalfCheetah-1] \
        [--eval-episodes 1000 10000 30000] [--native-episodes 1000] [--quick]

Each K trains K seeds in one process (``train_seeds``: K environments in lockstep, one vmapped
update); the rate is K × the logged env-steps/s after warm-up and compilation (steps > 2,000;
uniform actions until 1,000). The CPU figures run in a subprocess with JAX_PLATFORMS=cpu. Meant to
finish in about 8 minutes on a GPU machine (fewer --steps or --cpu-ks if not). On a GPU the
replay rows are mirrored on the device (``DeviceMirror``); ``--host-buffer-ks`` also measures those
K with the mirror off (``M2TD3_DEVICE_BUFFER=0``: mini-batches gathered on the host and copied
every step), to show what the mirror brings.

The evaluation part (``eval``) runs full 1,000-step episodes of an untrained actor (the cost of
a trained one: the same network) spread over the scenario's grid: on mjx, each size of
``--eval-episodes`` as one compiled call (``run_episodes_mjx``, one wave), twice, so that the
second call's env-steps/s are the run alone and the difference is the compilation; on native,
``--native-episodes`` through the evaluation engine with a worker per core, on the same host.
On a GPU machine ``--parts eval`` is meant to finish within 10 minutes (the training part took
about 8 more). ``--quick`` is a CPU smoke size (mjx 8 and 32 episodes, native 32; a few
minutes). The last line is JSON with the device name.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

os.environ.setdefault("XLA_PYTHON_CLIENT_PREALLOCATE", "false")


def measure(ks: list[int], steps: int) -> dict[str, float]:
    from m2td3.run_folder import TrainConfig, read_metrics
    from m2td3.training.loop import train_seeds

    rates = {}
    with tempfile.TemporaryDirectory() as tmp:
        for k in ks:
            config = TrainConfig.create(
                "HalfCheetah-1", "m2td3", steps=steps, log_interval=250,
                overrides={"start_steps": 1000},
            )  # fmt: skip
            dirs = [Path(tmp) / f"k{k}_{s}" for s in range(k)]
            train_seeds(config, list(range(k)), dirs)
            windows = [r for r in read_metrics(dirs[0], "train") if r["step"] > 2000]
            rate = len(windows) / sum(1.0 / r["steps_per_second"] for r in windows)
            rates[str(k)] = round(k * rate, 1)
            print(f"K = {k}: {rates[str(k)]} env-steps/s", file=sys.stderr)
    return rates


def evaluation_rates(
    scenario: str, mjx_sizes: list[int], native_episodes: int
) -> dict[str, object]:
    """Env-steps/s of grid-evaluation episodes on mjx (one compiled call per size) and native."""
    import jax
    import jax.numpy as jnp
    import numpy as np

    from m2td3.algorithms.networks import Actor
    from m2td3.evaluation.engine import default_workers, rollout_seed, run_episodes
    from m2td3.evaluation.mjx_grid import run_episodes_mjx
    from m2td3.scenarios import get_scenario
    from m2td3.scenarios.spec import scenario_spec

    info = get_scenario(scenario)
    spec = scenario_spec(info)
    actor = Actor(spec.action_dim, spec.max_action)
    params = actor.init(jax.random.PRNGKey(0), jnp.zeros((1, spec.obs_dim), jnp.float32))
    grid = info.uncertainty_set.grid(10)

    def plan(n: int) -> tuple[list[np.ndarray], list[int]]:
        return [grid[i % len(grid)] for i in range(n)], [rollout_seed(0, i, 0) for i in range(n)]

    result: dict[str, object] = {"scenario": info.name, "mjx": {}, "native": {}}
    for n in mjx_sizes:
        omegas, seeds = plan(n)
        calls = []
        for _ in range(2):  # the first call compiles the wave program, the second reuses it
            start = time.perf_counter()
            _, lengths = run_episodes_mjx(actor, params, info, omegas, seeds, wave_size=n)
            calls.append(time.perf_counter() - start)
        steps = int(lengths.sum())
        result["mjx"][str(n)] = {
            "env_steps": steps,
            "first_call_s": round(calls[0], 2),
            "second_call_s": round(calls[1], 2),
            "compile_s": round(calls[0] - calls[1], 2),
            "env_steps_per_s": round(steps / calls[1], 1),
        }
        print(f"mjx, {n} episodes: {steps / calls[1]:.0f} env-steps/s", file=sys.stderr)
    forward = jax.jit(actor.apply)  # the policy where a user's evaluation would run it

    def act(obs: np.ndarray) -> np.ndarray:
        return np.asarray(forward(params, np.asarray(obs, np.float32)))

    if native_episodes:
        omegas, seeds = plan(native_episodes)
        start = time.perf_counter()
        workers = default_workers()  # a worker process per core
        _, lengths = run_episodes(act, info, omegas, seeds, workers=workers)
        elapsed = time.perf_counter() - start
        result["native"] = {
            "episodes": native_episodes,
            "workers": workers,
            "env_steps": int(lengths.sum()),
            "seconds": round(elapsed, 2),
            "env_steps_per_s": round(int(lengths.sum()) / elapsed, 1),
        }
        print(f"native: {lengths.sum() / elapsed:.0f} env-steps/s", file=sys.stderr)
    return result


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--parts", nargs="+", choices=["train", "eval"], default=["train", "eval"])
    parser.add_argument("--ks", type=int, nargs="+", default=[1, 10, 50])
    parser.add_argument("--cpu-ks", type=int, nargs="*", default=[1, 10])
    parser.add_argument("--steps", type=int, default=3000)
    parser.add_argument("--host-buffer-ks", type=int, nargs="*", default=[])
    parser.add_argument("--eval-scenario", default="HalfCheetah-1")
    parser.add_argument("--eval-episodes", type=int, nargs="*", default=[1000, 10000, 30000])
    parser.add_argument("--native-episodes", type=int, default=1000)
    parser.add_argument("--quick", action="store_true", help="a CPU smoke size of --parts eval")
    parser.add_argument("--child-ks", type=int, nargs="*", help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.quick:
        args.parts, args.eval_episodes, args.native_episodes = ["eval"], [8, 32], 32
    import jax

    from m2td3.training.buffer import device_buffer_wanted

    if args.child_ks is not None:
        print(json.dumps(measure(args.child_ks, args.steps)))
        return
    device = jax.devices()[0]
    result = {
        "benchmark": "gpu_throughput",
        "device": f"{device.platform}: {device.device_kind}",
        "device_buffer": device_buffer_wanted(),
        "host_cpus": os.cpu_count(),
    }
    if "eval" in args.parts:
        result["evaluation"] = evaluation_rates(
            args.eval_scenario, args.eval_episodes, args.native_episodes
        )
    if "train" not in args.parts:
        print(json.dumps(result))
        return
    result["default_device"] = measure(args.ks, args.steps)
    children = {
        "cpu": (args.cpu_ks, {"JAX_PLATFORMS": "cpu"}),
        "default_device_host_buffer": (args.host_buffer_ks, {"M2TD3_DEVICE_BUFFER": "0"}),
    }
    for name, (ks, env) in children.items():
        if ks:
            child = subprocess.run(
                [sys.executable, __file__, "--steps", str(args.steps), "--child-ks", *map(str, ks)],
                capture_output=True, text=True, env={**os.environ, **env},
            )  # fmt: skip
            result[name] = json.loads(child.stdout.strip().splitlines()[-1])
    print(json.dumps(result))


if __name__ == "__main__":
    main()
