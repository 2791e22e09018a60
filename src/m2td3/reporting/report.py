"""``m2td3 report``: tables (Markdown, CSV) and figures (PNG) from evaluated run folders."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from m2td3.errors import M2TD3Error
from m2td3.reporting.figures import (
    candidate_traces,
    learning_curves,
    omega_curves,
    omega_landscapes,
)
from m2td3.reporting.tables import (
    adversarial_markdown,
    adversarial_rows,
    aggregate,
    csv_table,
    find_adversarial_runs,
    find_runs,
    markdown_table,
)
from m2td3.run_folder import ReportFolder, exclusive, write_bytes


def write_report(
    paths: list[Path],
    out_dir: Path,
    stats: str | None = None,
    bounds: dict[str, tuple[float, float]] | None = None,
    reps: int = 2000,
    include_unfinished: bool = False,
) -> dict[str, object]:
    """Grid-evaluated runs give table.md/csv and the figures; force-setting runs with an
    adversarial estimate give table9.md/csv (the seed's Table 9 layout). Runs that could not
    be reported are listed under the table with the reason. Every run is reported at its own
    last checkpoint; unfinished runs are left out unless ``include_unfinished``."""
    out_dir = Path(out_dir)
    if stats not in (None, "rliable"):
        raise M2TD3Error(f"--stats takes rliable, got {stats!r}")
    if out_dir.exists() and not out_dir.is_dir():
        raise M2TD3Error(f"--out {out_dir} is a file; give a folder for the report")
    records, left_out = find_runs(paths, include_unfinished)
    with exclusive(ReportFolder(out_dir).lock_file, "report folder"):
        result = _write(paths, out_dir, records, left_out)
        if stats == "rliable" and records:
            result["stats"] = write_robust_statistics(records, ReportFolder(out_dir), bounds, reps)
        return result


def write_robust_statistics(
    records: list, report: ReportFolder, bounds: dict[str, tuple[float, float]] | None, reps: int
) -> dict[str, object]:
    """IQM, mean and probability of improvement across seeds (and scenarios) for R_worst and
    R_average (docs/statistics.md): stats.md, stats.csv and one interval figure per metric.
    Several scenarios are normalised by ``bounds``, by default (0, the scenario's mean R_ref over
    the reported runs)."""
    from m2td3.reporting import robust_stats

    scenarios_seen = sorted({r.scenario for r in records})
    if bounds is None and len(scenarios_seen) > 1:
        reference = {
            s: float(np.mean([r.summary["last"]["reference"] for r in records if r.scenario == s]))
            for s in scenarios_seen
        }
        bounds = robust_stats.reference_bounds(reference)
    markdown, rows, figures = [], [], []
    for metric in ("worst", "average"):
        entries = [(r.label, r.scenario, r.seed, r.summary["last"][metric]) for r in records]
        scenarios, scores = robust_stats.score_matrices(entries)
        result = robust_stats.robust_statistics(
            scores, scenarios, bounds=bounds if len(scenarios) > 1 else None, metric=metric,
            reps=reps,
        )  # fmt: skip
        markdown.append(robust_stats.markdown_table(result))
        rows.append(robust_stats.csv_table(result))
        figures.append(
            robust_stats.interval_figure(result, report.figure("intervals", f"R_{metric}"))
        )
    write_bytes(report.stats_md, "\n".join(markdown).encode())
    header, *body = rows[0].splitlines(keepends=True)
    csv = header + "".join(body) + "".join(r.split("\n", 1)[1] for r in rows[1:])
    write_bytes(report.stats_csv, csv.encode())
    return {"markdown": "\n".join(markdown), "figures": figures}


def _write(paths, out_dir: Path, records, left_out) -> dict[str, object]:
    report = ReportFolder(out_dir)
    rows = aggregate(records)
    markdown = markdown_table(rows) if rows else ""
    if left_out:
        markdown += "\nLeft out:\n\n" + "".join(
            f"- {item.run_dir}: {item.reason}\n" for item in left_out
        )
    figures = []
    if rows:
        write_bytes(report.table_md, markdown.encode())
        write_bytes(report.table_csv, csv_table(rows).encode())
        figures = [
            *learning_curves(records, out_dir),
            *omega_landscapes(records, out_dir),
            *candidate_traces(records, out_dir),
            *omega_curves(records, out_dir),
        ]
    adversarial = adversarial_rows(find_adversarial_runs(paths)[0])
    if adversarial:
        write_bytes(report.table9_md, adversarial_markdown(adversarial).encode())
        write_bytes(report.table9_csv, csv_table(adversarial, ("reference", "worst")).encode())
    return {
        "rows": rows,
        "markdown": markdown,
        "figures": figures,
        "out_dir": out_dir,
        "adversarial_rows": adversarial,
        "left_out": left_out,
    }
