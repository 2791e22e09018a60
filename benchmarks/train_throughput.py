"""Env-steps/s of the full training loop after warm-up, one thread, one core.

    python benchmarks/train_throughput.py [--scenario HalfCheetah-1] [--algorithms m2td3 td3]
        [--steps 6000] [--warmup 2000]

Each algorithm trains for ``--steps`` steps with a 1000-step uniform-action phase (learning starts
at step 100 as in the paper); the rate is measured over the steps after ``--warmup`` (compilation
and the uniform phase excluded). The process is pinned to one core and XLA to one thread. The last
line is JSON.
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

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("XLA_FLAGS", "--xla_cpu_multi_thread_eigen=false")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenario", default="HalfCheetah-1")
    parser.add_argument(
        "--algorithms",
        nargs="+",
        default=["m2td3", "td3"],
        help="names, or 'all' for every algorithm",
    )
    parser.add_argument("--steps", type=int, default=6000)
    parser.add_argument("--warmup", type=int, default=2000)
    args = parser.parse_args()
    if hasattr(os, "sched_setaffinity"):
        os.sched_setaffinity(0, {sorted(os.sched_getaffinity(0))[0]})

    from m2td3.run_folder import TrainConfig, read_metrics
    from m2td3.training.loop import train

    # "all": every method of the ω setting (the force-setting ones: --scenario HalfCheetahAdv
    # --algorithms m2td3-adv m2ddpg-adv).
    every = [
        "td3",
        "dr",
        "m2td3",
        "soft-m2td3",
        "m2ddpg",
        "m3ddpg",
        "rarl-ddpg",
        "rarl-td3",
        "rarl-trpo",
    ]
    names = every if args.algorithms == ["all"] else args.algorithms
    results = {}
    for algorithm in names:
        # RARL alternates every 1,000 steps here so both of its learners are timed.
        config = TrainConfig.create(
            args.scenario,
            algorithm,
            seed=0,
            steps=args.steps,
            log_interval=500,
            overrides={"start_steps": 1000, "rarl_phase_steps": 1000, "trpo_batch_steps": 1000},
        )
        with tempfile.TemporaryDirectory() as tmp:
            train(config, Path(tmp) / "run")
            windows = [
                r for r in read_metrics(Path(tmp) / "run", "train") if r["step"] > args.warmup
            ]
        # Harmonic mean of the 500-step windows = total steps / total time.
        rate = len(windows) / sum(1.0 / r["steps_per_second"] for r in windows)
        results[algorithm] = round(rate, 1)
        print(f"{algorithm:>12} on {args.scenario}: {rate:7.1f} env-steps/s", file=sys.stderr)

    commit = subprocess.run(
        ["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True
    ).stdout.strip()
    print(
        json.dumps(
            {
                "benchmark": "train_throughput",
                "scenario": args.scenario,
                "env_steps_per_second": results,
                "threads": 1,
                "commit": commit,
                "machine": platform.processor() or platform.machine(),
                "cpus": os.cpu_count(),
            }
        )
    )


if __name__ == "__main__":
    main()
