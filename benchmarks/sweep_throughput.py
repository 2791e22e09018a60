"""Aggregate env-steps/s of M2TD3 training: 1 vs 2 worker processes, and K seeds per process.

    python benchmarks/sweep_throughput.py [--scenario HalfCheetah-1] [--steps 5000] [--ks 1 2 4]

Workers: 1 or 2 independent single-seed runs at once (one thread each), summed. K seeds: one
process trains K seeds with vmapped updates (``train_seeds``), K × its steps/s. Rates are taken
after warm-up and compilation (from the runs' logged windows after step 3,000; uniform actions
until 1,000). On a GPU machine, run with ``--ks 1 4 10``. The last line is JSON.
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
os.environ.update({k: ENV[k] for k in ("OMP_NUM_THREADS", "XLA_FLAGS")})


def _rate(run_dir: Path, after: int) -> float:
    from m2td3.run_folder import read_metrics

    windows = [r for r in read_metrics(run_dir, "train") if r["step"] > after]
    return len(windows) / sum(1.0 / r["steps_per_second"] for r in windows)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenario", default="HalfCheetah-1")
    parser.add_argument("--steps", type=int, default=5000)
    parser.add_argument("--ks", type=int, nargs="+", default=[1, 2, 4])
    parser.add_argument(
        "--grouped", type=int, nargs="*", default=[2, 4],
        help="K for the sweep's grouped configuration: 2 processes of K seeds each.",
    )  # fmt: skip
    args = parser.parse_args()
    after = 3000
    common = [
        "--scenario",
        args.scenario,
        "--algorithm",
        "m2td3",
        "--steps",
        str(args.steps),
        "--set",
        "start_steps=1000",
        "--log-interval",
        "500",
        "--no-progress",
    ]
    results: dict[str, float] = {}
    with tempfile.TemporaryDirectory() as tmp:
        for workers in (1, 2):
            procs, dirs = [], []
            for w in range(workers):
                run = Path(tmp) / f"w{workers}_{w}"
                dirs.append(run)
                procs.append(
                    subprocess.Popen(
                        [
                            sys.executable,
                            "-m",
                            "m2td3.cli",
                            "train",
                            *common,
                            "--seed",
                            str(w),
                            "--run-dir",
                            str(run),
                        ],
                        env=ENV,
                        stdout=subprocess.DEVNULL,
                    )
                )
            for proc in procs:
                proc.wait()
            results[f"workers_{workers}"] = round(sum(_rate(d, after) for d in dirs), 1)
            print(
                f"{workers} worker(s): {results[f'workers_{workers}']} env-steps/s", file=sys.stderr
            )
        from m2td3.run_folder import TrainConfig
        from m2td3.training.loop import train_seeds

        for k in args.ks:
            config = TrainConfig.create(
                args.scenario,
                "m2td3",
                steps=args.steps,
                log_interval=500,
                overrides={"start_steps": 1000},
            )
            dirs = [Path(tmp) / f"k{k}_{s}" for s in range(k)]
            train_seeds(config, list(range(k)), dirs)
            results[f"seeds_per_process_{k}"] = round(k * _rate(dirs[0], after), 1)
            print(
                f"K = {k} seeds in one process: {results[f'seeds_per_process_{k}']} env-steps/s",
                file=sys.stderr,
            )
        for k in args.grouped:  # what `m2td3 sweep --workers 2 --seeds-per-process K` runs
            procs, firsts = [], []
            for w in range(2):
                root = Path(tmp) / f"g{k}_{w}"
                seeds = ",".join(str(w * k + s) for s in range(k))
                procs.append(
                    subprocess.Popen(
                        [
                            sys.executable,
                            "-m",
                            "m2td3.cli",
                            "train",
                            *common,
                            "--seeds",
                            seeds,
                            "--run-dir",
                            str(root),
                        ],
                        env=ENV,
                        stdout=subprocess.DEVNULL,
                    )
                )
                firsts.append(root / f"{args.scenario}__m2td3__s{w * k}")
            for proc in procs:
                proc.wait()
            results[f"workers_2_seeds_per_process_{k}"] = round(
                k * sum(_rate(d, after) for d in firsts), 1
            )
            print(
                f"2 processes × K = {k}: {results[f'workers_2_seeds_per_process_{k}']} env-steps/s",
                file=sys.stderr,
            )
    commit = subprocess.run(
        ["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True
    ).stdout.strip()
    print(
        json.dumps(
            {
                "benchmark": "sweep_throughput",
                "scenario": args.scenario,
                "aggregate_env_steps_per_second": results,
                "commit": commit,
                "machine": platform.machine(),
                "cpus": os.cpu_count(),
            }
        )
    )


if __name__ == "__main__":
    main()
