"""Env-steps/s of the full training loop after warm-up, one thread, one core.

    python benchmarks/train_throughput.py [--scenario HalfCheetah-1] [--algorithms m2td3 td3]
        [--steps 6000] [--warmup 2000] [--evaluate-every N [--eval-points 10 --eval-episodes 10]]

Each algorithm trains for ``--steps`` steps with a 1000-step uniform-action phase (learning starts
at step 100 as in the paper); the rate is measured over the steps after ``--warmup`` (compilation
and the uniform phase excluded). The process is pinned to one core and XLA to one thread. The last
line is JSON.

``--evaluate-every N`` measures the cost of learning curves while training (issue 23): each
algorithm trains twice with checkpoints every N steps, without and with the background grid
evaluation of every checkpoint; the process is then not pinned, so the evaluation process can
take the other core, as it would for a user.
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
    parser.add_argument("--evaluate-every", type=int, default=None)
    parser.add_argument("--eval-points", type=int, default=10)
    parser.add_argument("--eval-episodes", type=int, default=10)
    args = parser.parse_args()
    if hasattr(os, "sched_setaffinity") and args.evaluate_every is None:
        os.sched_setaffinity(0, {sorted(os.sched_getaffinity(0))[0]})

    from m2td3.run_folder import TrainConfig, read_metrics
    from m2td3.training.background import EvaluateEvery
    from m2td3.training.loop import train

    variants: list[EvaluateEvery | None] = [None]
    if args.evaluate_every is not None:
        variants.append(EvaluateEvery(args.evaluate_every, args.eval_points, args.eval_episodes))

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
        for background in variants:
            # RARL alternates every 1,000 steps here so both of its learners are timed.
            config = TrainConfig.create(
                args.scenario,
                algorithm,
                seed=0,
                steps=args.steps,
                log_interval=500,
                checkpoint_interval=args.evaluate_every,
                overrides={
                    "start_steps": 1000,
                    "rarl_phase_steps": 1000,
                    "trpo_batch_steps": 1000,
                },
            )
            with tempfile.TemporaryDirectory() as tmp:
                train(config, Path(tmp) / "run", evaluate_every=background)
                windows = [
                    r for r in read_metrics(Path(tmp) / "run", "train") if r["step"] > args.warmup
                ]
                evaluated = len(read_metrics(Path(tmp) / "run", "eval"))
            # Harmonic mean of the 500-step windows = total steps / total time.
            rate = len(windows) / sum(1.0 / r["steps_per_second"] for r in windows)
            name = algorithm if background is None else f"{algorithm}+evaluate-every"
            results[name] = round(rate, 1)
            extra = "" if background is None else f" ({evaluated} checkpoints evaluated)"
            print(f"{name:>12} on {args.scenario}: {rate:7.1f} env-steps/s{extra}", file=sys.stderr)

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
                "evaluate_every": args.evaluate_every,
                "eval_points": args.eval_points if args.evaluate_every else None,
                "eval_episodes": args.eval_episodes if args.evaluate_every else None,
                "load_average": [round(x, 2) for x in os.getloadavg()],
                "commit": commit,
                "machine": platform.processor() or platform.machine(),
                "cpus": os.cpu_count(),
            }
        )
    )


if __name__ == "__main__":
    main()
