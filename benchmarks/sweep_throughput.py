"""Aggregate env-steps/s of M2TD3 training as a sweep runs it: worker processes × seeds per
process, each with and without pinning every process to a core of its own.

    python benchmarks/sweep_throughput.py [--scenario HalfCheetah-1] [--steps 5000] \\
        [--ks 1 4] [--workers 1 2] [--pin both|on|off]

Each configuration starts ``workers`` processes of ``m2td3 train --seeds`` with K seeds each
(one vmapped update per step) at once, one thread each by the environment, and sums K × each
process's rate after warm-up and compilation (its logged windows after step 3,000; uniform
actions until 1,000). "Pinned" gives process w the CPU affinity {core w}, as ``m2td3 sweep`` does
(``CorePool``): JAX sizes its CPU thread pool by the affinity, and ``XLA_FLAGS`` does not cap
it. The target of issue 13 is 1,170 env-steps/s on 2 cores. The last line is JSON.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import tempfile
from pathlib import Path

ENV = {
    **os.environ,
    "OMP_NUM_THREADS": "1",
    "XLA_FLAGS": "--xla_cpu_multi_thread_eigen=false intra_op_parallelism_threads=1",
}


def _rate(run_dir: Path, after: int) -> float:
    from m2td3.run_folder import read_metrics

    windows = [r for r in read_metrics(run_dir, "train") if r["step"] > after]
    return len(windows) / sum(1.0 / r["steps_per_second"] for r in windows)


def _pin(core: int):
    return lambda: os.sched_setaffinity(0, {core})


def measure(args: argparse.Namespace, tmp: Path, workers: int, k: int, pinned: bool) -> float:
    """Aggregate env-steps/s of ``workers`` processes of K seeds each, run at once."""
    cores = sorted(os.sched_getaffinity(0))
    procs, firsts = [], []
    for w in range(workers):
        root = tmp / f"w{workers}_k{k}_{'pin' if pinned else 'free'}_{w}"
        seeds = [w * k + s for s in range(k)]
        command = [
            sys.executable, "-m", "m2td3.cli", "train", "--scenario", args.scenario,
            "--algorithm", "m2td3", "--steps", str(args.steps), "--set", "start_steps=1000",
            "--log-interval", "500", "--no-progress", "--seeds", ",".join(map(str, seeds)),
            "--run-dir", str(root),
        ]  # fmt: skip
        preexec = _pin(cores[w % len(cores)]) if pinned else None
        procs.append(
            subprocess.Popen(command, env=ENV, stdout=subprocess.DEVNULL, preexec_fn=preexec)
        )
        firsts.append(root / f"{args.scenario}__m2td3__s{seeds[0]}")
    for proc in procs:
        if proc.wait() != 0:
            raise SystemExit(f"a training process failed ({workers} workers, K = {k})")
    return round(k * sum(_rate(d, 3000) for d in firsts), 1)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenario", default="HalfCheetah-1")
    parser.add_argument("--steps", type=int, default=5000)
    parser.add_argument("--ks", type=int, nargs="+", default=[1, 4])
    parser.add_argument("--workers", type=int, nargs="+", default=[1, 2])
    parser.add_argument("--pin", choices=("both", "on", "off"), default="both")
    args = parser.parse_args()
    pins = {"both": (False, True), "on": (True,), "off": (False,)}[args.pin]
    results: dict[str, float] = {}
    with tempfile.TemporaryDirectory() as tmp:
        for pinned in pins:
            for workers in args.workers:
                for k in args.ks:
                    name = f"workers_{workers}_seeds_per_process_{k}" + (
                        "_pinned" if pinned else ""
                    )
                    results[name] = measure(args, Path(tmp), workers, k, pinned)
                    print(f"{name}: {results[name]} env-steps/s", file=sys.stderr, flush=True)
    commit = subprocess.run(
        ["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True
    ).stdout.strip()
    print(
        json.dumps(
            {
                "benchmark": "sweep_throughput",
                "scenario": args.scenario,
                "steps": args.steps,
                "aggregate_env_steps_per_second": results,
                "commit": commit,
                "machine": platform.machine(),
                "cpus": os.cpu_count(),
                "load_average_1min": round(os.getloadavg()[0], 2),
            }
        )
    )


if __name__ == "__main__":
    main()
