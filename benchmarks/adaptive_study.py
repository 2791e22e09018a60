"""Adaptive against full worst-case evaluation on saved policies (issue 30's measurement).

    python benchmarks/adaptive_study.py [--root runs/adaptive-study] [--delta 0.01]
        [--plan Hopper-2:td3:8000:2000,Hopper-3:td3:8000:2000,HalfCheetah-2:td3:8000:4000]
        [--seeds 0,1] [--workers 2]

Each plan entry ``SCENARIO:ALGORITHM:STEPS:CHECKPOINT_INTERVAL`` trains one short run per seed
(resumed or reused when its folder exists), and every checkpoint is evaluated with the full
protocol (10 points per dimension, 30 episodes; cached in the run, so a rerun reuses it). The
adaptive evaluation runs the protocol's own episodes (the same seeds and policy rows), so its
result on a policy is what :func:`m2td3.evaluation.adaptive.replay` computes from the full grid's
returns: the study replays it on each saved grid (a real adaptive run of a few of them agrees bit
for bit, ``tests/test_adaptive.py``). Reported per scenario: policies, how often R_worst agrees
exactly, the largest |difference|, and the env-steps the adaptive evaluation would have run (the
grid episodes it skips, at their full lengths, plus the reference episodes it always runs), for
each of the bounds (``neighbours``, the default, and ``own``).
The last line is JSON.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("XLA_FLAGS", "--xla_cpu_multi_thread_eigen=false")

DEFAULT_PLAN = "Hopper-2:td3:8000:2000,Hopper-3:td3:4000:1000,HalfCheetah-2:td3:4000:2000"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--root", type=Path, default=Path("runs/adaptive-study"))
    parser.add_argument("--plan", default=DEFAULT_PLAN)
    parser.add_argument("--seeds", default="0,1")
    parser.add_argument("--delta", type=float, default=0.01)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument(
        "--replay-only",
        action="store_true",
        help="no training or evaluation: replay every full grid already saved under --root",
    )
    args = parser.parse_args()

    import numpy as np

    from m2td3.evaluation.adaptive import BOUNDS, DEFAULT_BOUND, replay
    from m2td3.evaluation.runs import evaluate_run
    from m2td3.run_folder import RunFolder, TrainConfig, run_name
    from m2td3.run_folder.grid import GridEvaluation
    from m2td3.training.loop import train

    per_scenario: dict[str, dict] = {}
    for entry in args.plan.split(","):
        scenario, algorithm, steps, interval = entry.split(":")
        for seed in (int(s) for s in args.seeds.split(",")):
            folder = args.root / run_name(scenario, algorithm, seed)
            if args.replay_only and not folder.is_dir():
                continue
            config = TrainConfig.create(
                scenario, algorithm, seed=seed, steps=int(steps),
                checkpoint_interval=int(interval), overrides={"start_steps": 1000},
            )  # fmt: skip
            run = RunFolder(folder)
            if not args.replay_only:
                if not run.finished():
                    train(config, folder, resume=run.is_run())
                evaluate_run(folder, "all", 10, 30, seed=0, workers=args.workers)
            for step in run.policy_steps():
                if not run.grid(step).with_suffix(".npz").exists():
                    continue  # --replay-only: not evaluated (yet)
                full = GridEvaluation.load(run.grid(step))
                shape = (full.points_per_dim,) * full.omegas.shape[1]
                reference_steps = int(full.reference_lengths.sum())
                for bound in BOUNDS:
                    seen, sizes = replay(full.returns, args.delta, shape, bound)
                    complete = ~np.isnan(seen).any(axis=1)
                    adaptive_worst = float(full.returns.mean(axis=1)[complete].min())
                    row = {
                        "run": folder.name,
                        "step": step,
                        "full_worst": full.worst,
                        "adaptive_worst": adaptive_worst,
                        "agree": adaptive_worst == full.worst,
                        "full_env_steps": int(full.lengths.sum()) + reference_steps,
                        "adaptive_env_steps": int(full.lengths[~np.isnan(seen)].sum())
                        + reference_steps,
                        "points_in_play": sizes,
                    }
                    per_scenario.setdefault((scenario, bound), []).append(row)
                    print(
                        f"{scenario} {folder.name} step {step}, {bound} bound: R_worst full "
                        f"{full.worst:.2f}, adaptive {adaptive_worst:.2f}; env-steps "
                        f"{row['full_env_steps']:,} -> {row['adaptive_env_steps']:,}; points in "
                        f"play {sizes}",
                        file=sys.stderr,
                        flush=True,
                    )
    if not per_scenario:
        raise SystemExit(f"no evaluated policy under {args.root}")
    summary: dict[str, dict] = {}
    for (scenario, bound), rows in per_scenario.items():
        full_steps = sum(r["full_env_steps"] for r in rows)
        adaptive_steps = sum(r["adaptive_env_steps"] for r in rows)
        summary.setdefault(bound, {})[scenario] = {
            "policies": len(rows),
            "exact_agreement": sum(r["agree"] for r in rows),
            "largest_difference": max(abs(r["full_worst"] - r["adaptive_worst"]) for r in rows),
            "full_env_steps": full_steps,
            "adaptive_env_steps": adaptive_steps,
            "fewer_env_steps": round(full_steps / adaptive_steps, 2),
        }
        print(f"{scenario}, {bound} bound: {summary[bound][scenario]}", file=sys.stderr)
    commit = subprocess.run(
        ["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True
    ).stdout.strip()
    print(
        json.dumps(
            {
                "benchmark": "adaptive_study",
                "delta": args.delta,
                "default_bound": DEFAULT_BOUND,
                "bounds": summary,
                "policies": sum(s["policies"] for s in summary[DEFAULT_BOUND].values()),
                "exact_agreement": {
                    bound: sum(s["exact_agreement"] for s in scenarios.values())
                    for bound, scenarios in summary.items()
                },
                "commit": commit,
                "load_average": [round(x, 2) for x in os.getloadavg()],
            }
        )
    )


if __name__ == "__main__":
    main()
