"""Opt-in learning check (not in CI): TD3, DR and M2TD3 on InvertedPendulum-1, reduced budget.

    python benchmarks/learning_check.py [--steps 100000] [--start-steps 10000] [--seeds 0 1 2]
        [--parallel 2] [--out runs/learning_check]

Each (algorithm, seed) trains with ``--steps`` environment steps (``start_steps`` uniform warm-up),
then its last checkpoint is evaluated on the full grid (10 points × 30 episodes). Runs execute as
separate processes, ``--parallel`` at a time, one thread each; finished runs are skipped and
interrupted ones resumed. Prints the report table; the last line is JSON.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

ENV = {**os.environ, "OMP_NUM_THREADS": "1", "XLA_FLAGS": "--xla_cpu_multi_thread_eigen=false"}


def job(out: Path, algorithm: str, seed: int, steps: int, start_steps: int) -> Path:
    run = out / f"InvertedPendulum-1__{algorithm}__s{seed}"
    cli = [sys.executable, "-m", "m2td3.cli"]
    if not (run / "summary.json").exists():
        if (run / "config.json").exists():
            args = ["train", "--resume", str(run)]
        else:
            args = [
                "train",
                "--scenario",
                "InvertedPendulum-1",
                "--algorithm",
                algorithm,
                "--seed",
                str(seed),
                "--steps",
                str(steps),
                "--checkpoint-interval",
                str(steps // 4),
                "--set",
                f"start_steps={start_steps}",
                "--run-dir",
                str(run),
            ]
        subprocess.run([*cli, *args, "--no-progress"], check=True, env=ENV)
    subprocess.run(
        [*cli, "evaluate", str(run), "--workers", "1", "--no-progress"], check=True, env=ENV
    )
    return run


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=100_000)
    parser.add_argument("--start-steps", type=int, default=10_000)
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    parser.add_argument("--algorithms", nargs="+", default=["td3", "dr", "m2td3"])
    parser.add_argument("--parallel", type=int, default=2)
    parser.add_argument("--out", type=Path, default=Path("runs/learning_check"))
    args = parser.parse_args()
    jobs = [(a, s) for a in args.algorithms for s in args.seeds]
    with ThreadPoolExecutor(args.parallel) as pool:
        runs = list(
            pool.map(lambda j: job(args.out, j[0], j[1], args.steps, args.start_steps), jobs)
        )
    from m2td3.reporting.report import write_report

    result = write_report(runs, args.out / "report")
    print(result["markdown"])
    print(
        json.dumps(
            {
                "benchmark": "learning_check",
                "scenario": "InvertedPendulum-1",
                "steps": args.steps,
                "start_steps": args.start_steps,
                "rows": result["rows"],
            }
        )
    )


if __name__ == "__main__":
    main()
