"""Full-grid agreement of the mjx backend with native on saved policies (docs/scenarios.md).

    python benchmarks/mjx_grid_agreement.py RUN [RUN ...] [--points 10] [--episodes 30]

Each run's last checkpoint is evaluated on the protocol's grid twice, with
``m2td3.Run.evaluate()`` on the native backend and with ``backend="mjx"`` (results cached in the
run's ``evaluation/`` and ``evaluation-mjx/`` folders: a rerun reads them), and the script
prints, per run, R_worst / R_average / R_ref on both, their differences, the worst ω of each,
the largest per-point difference of the mean return, and the time each took. The last line is
one JSON object.
"""

from __future__ import annotations

import argparse
import json
import os
import time
from typing import Literal

import numpy as np

import m2td3
from m2td3.run_folder import RunFolder
from m2td3.run_folder.grid import GridEvaluation

BACKENDS: tuple[Literal["native", "mjx"], ...] = ("native", "mjx")


def compare(run_dir: str, points: int, episodes: int) -> dict:
    run = m2td3.Run(run_dir)
    row: dict = {"run": run_dir, "scenario": run.config.scenario}
    grids = {}
    for backend in BACKENDS:
        start = time.perf_counter()
        result = run.evaluate(points=points, episodes=episodes, backend=backend)
        row[f"{backend}_seconds"] = round(time.perf_counter() - start, 1)
        stem = RunFolder(run_dir).on_backend(backend).grid(result.step)
        grids[backend] = GridEvaluation.load(stem)
        row["step"] = result.step
    native, mjx = grids["native"], grids["mjx"]
    for name in ("worst", "average", "reference"):
        row[f"native_{name}"] = float(getattr(native, name))
        row[f"mjx_{name}"] = float(getattr(mjx, name))
        row[f"diff_{name}"] = float(getattr(mjx, name) - getattr(native, name))
    row["native_worst_omega"] = native.worst_omega.tolist()
    row["mjx_worst_omega"] = mjx.worst_omega.tolist()
    point_means = np.abs(mjx.returns.mean(axis=1) - native.returns.mean(axis=1))
    row["max_point_mean_diff"] = float(point_means.max())
    row["max_episode_diff"] = float(np.abs(mjx.returns - native.returns).max())
    row["same_lengths_share"] = float(np.mean(mjx.lengths == native.lengths))
    return row


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("runs", nargs="+")
    parser.add_argument("--points", type=int, default=10)
    parser.add_argument("--episodes", type=int, default=30)
    args = parser.parse_args(argv)
    rows = [compare(run, args.points, args.episodes) for run in args.runs]
    for r in rows:
        print(
            f"{r['scenario']} step {r['step']:,}: R_worst native {r['native_worst']:.1f} / mjx "
            f"{r['mjx_worst']:.1f} (Δ {r['diff_worst']:+.2f}), R_average "
            f"{r['native_average']:.1f} / {r['mjx_average']:.1f} (Δ {r['diff_average']:+.2f}), "
            f"R_ref {r['native_reference']:.1f} / {r['mjx_reference']:.1f}; worst ω "
            f"{r['native_worst_omega']} / {r['mjx_worst_omega']}; largest per-point mean Δ "
            f"{r['max_point_mean_diff']:.2f}; {r['native_seconds']} s / {r['mjx_seconds']} s"
        )
    result = {"rows": rows, "points": args.points, "episodes": args.episodes,
              "load_average": os.getloadavg()}  # fmt: skip
    print(json.dumps(result))
    return result


if __name__ == "__main__":
    main()
