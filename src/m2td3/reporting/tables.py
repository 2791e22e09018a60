"""Tables: per scenario × algorithm, avg ± s.e. over seeds of R_worst, R_average and R_ref."""

from __future__ import annotations

import csv
import io
from collections import defaultdict
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from m2td3.errors import M2TD3Error
from m2td3.training.storage import read_json

METRICS = ("worst", "average", "reference")


@dataclass
class RunRecord:
    """What a report needs of one evaluated run."""

    run_dir: Path
    scenario: str
    algorithm: str
    seed: int
    summary: dict[str, Any]  # evaluation/summary.json


def _run_folders(paths: list[Path]) -> list[Path]:
    folders = []
    for path in paths:
        path = Path(path)
        if not path.exists():
            raise M2TD3Error(f"no such run or folder: {path}")
        folders += (
            [path]
            if (path / "config.json").exists()
            else sorted(p for p in path.iterdir() if (p / "config.json").exists())
        )
    return folders


def _records(paths: list[Path], kind: str) -> list[RunRecord]:
    """Runs among ``paths`` whose ``kind/summary.json`` exists (kind: evaluation, adversarial)."""
    records = []
    for run in _run_folders(paths):
        summary_path = run / kind / "summary.json"
        if summary_path.exists():
            summary = read_json(summary_path, f"{kind} summary")
            records.append(
                RunRecord(
                    run, summary["scenario"], summary["algorithm"], int(summary["seed"]), summary
                )
            )
    return records


def find_adversarial_runs(paths: list[Path]) -> list[RunRecord]:
    """Runs among ``paths`` with an adversarial worst-case estimate (force setting)."""
    return _records(paths, "adversarial")


def _rows(
    records: list[RunRecord], metrics: tuple[str, ...], value: Callable[[RunRecord, str], float]
) -> list[dict[str, Any]]:
    """One row per (scenario, algorithm): the number of seeds and mean ± s.e. of each metric."""
    groups: dict[tuple[str, str], list[RunRecord]] = defaultdict(list)
    for record in records:
        groups[(record.scenario, record.algorithm)].append(record)
    rows = []
    for (scenario, algorithm), group in sorted(groups.items()):
        row: dict[str, Any] = {"scenario": scenario, "algorithm": algorithm, "seeds": len(group)}
        for metric in metrics:
            row[metric], row[f"{metric}_se"] = mean_and_standard_error(
                [value(r, metric) for r in group]
            )
        rows.append(row)
    return rows


def adversarial_rows(records: list[RunRecord]) -> list[dict[str, Any]]:
    """The seed's Table 9: per environment × method, reference and worst case, avg ± s.e."""
    return _rows(records, ("reference", "worst"), lambda r, m: r.summary[m])


def adversarial_markdown(rows: list[dict[str, Any]]) -> str:
    """Table 9 layout: one block per environment, methods as columns."""
    methods = sorted({r["algorithm"] for r in rows})
    lines = []
    for scenario in sorted({r["scenario"] for r in rows}):
        cells = {r["algorithm"]: r for r in rows if r["scenario"] == scenario}
        lines += [
            f"**{scenario}**",
            "",
            "| | " + " | ".join(methods) + " |",
            "|---|" + "---|" * len(methods),
        ]
        for metric, label in (("reference", "reference"), ("worst", "worst-case")):
            values = [
                f"{cells[m][metric]:.1f} ± {cells[m][metric + '_se']:.1f}" if m in cells else "–"
                for m in methods
            ]
            lines.append(f"| {label} | " + " | ".join(values) + " |")
        lines.append("")
    return "\n".join(lines)


def find_runs(paths: list[Path]) -> list[RunRecord]:
    """Grid-evaluated runs among ``paths`` (run folders, or folders holding run folders)."""
    records = _records(paths, "evaluation")
    if not records and not find_adversarial_runs(paths):
        raise M2TD3Error(
            f"no evaluated run under {', '.join(map(str, paths))}; run `m2td3 evaluate` first"
        )
    return records


def mean_and_standard_error(values: list[float]) -> tuple[float, float]:
    """Mean and standard error (sample std / √n); the error is 0 for a single value."""
    array = np.asarray(values, float)
    if array.size < 2:
        return float(array.mean()), 0.0
    return float(array.mean()), float(array.std(ddof=1) / np.sqrt(array.size))


def aggregate(records: list[RunRecord]) -> list[dict[str, Any]]:
    """One row per (scenario, algorithm): n seeds and mean ± s.e. at the last checkpoint."""
    return _rows(records, METRICS, lambda r, m: r.summary["last"][m])


def markdown_table(rows: list[dict[str, Any]]) -> str:
    lines = [
        "| scenario | algorithm | seeds | R_worst | R_average | R_ref |",
        "|---|---|---|---|---|---|",
    ]
    for row in rows:
        cells = [f"{row[m]:.1f} ± {row[f'{m}_se']:.1f}" for m in METRICS]
        lines.append(
            f"| {row['scenario']} | {row['algorithm']} | {row['seeds']} | "
            + " | ".join(cells)
            + " |"
        )
    return "\n".join(lines) + "\n"


def csv_table(rows: list[dict[str, Any]], metrics: tuple[str, ...] = METRICS) -> str:
    buffer = io.StringIO()
    fields = ["scenario", "algorithm", "seeds", *(f for m in metrics for f in (m, f"{m}_se"))]
    writer = csv.DictWriter(buffer, fieldnames=fields, lineterminator="\n")
    writer.writeheader()
    writer.writerows(rows)
    return buffer.getvalue()
