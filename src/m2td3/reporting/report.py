"""``m2td3 report``: tables (Markdown, CSV) and figures (PNG) from evaluated run folders."""

from __future__ import annotations

from collections import Counter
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
    if stats == "rliable":
        from m2td3.reporting.robust_stats import rliable_metrics

        rliable_metrics()  # a missing package is one line before any work
    with exclusive(ReportFolder(out_dir).lock_file, "report folder"):
        result = _write(paths, out_dir, records, left_out)
        if stats == "rliable" and records:
            result["stats"] = write_robust_statistics(records, ReportFolder(out_dir), bounds, reps)
        return result


def bootstrappable(records: list) -> tuple[list, list[str]]:
    """The records of configurations with at least two seeds on each scenario they ran (what a
    bootstrap over seeds needs), and for each other configuration why it is left out."""
    from m2td3.reporting.robust_stats import MIN_RUNS

    seeds = Counter((r.label, r.scenario) for r in records)
    few = {label: (scenario, n) for (label, scenario), n in sorted(seeds.items()) if n < MIN_RUNS}
    reasons = [f"{label} ({n} seed on {scenario})" for label, (scenario, n) in few.items()]
    return [r for r in records if r.label not in few], reasons


def write_robust_statistics(
    records: list, report: ReportFolder, bounds: dict[str, tuple[float, float]] | None, reps: int
) -> dict[str, object]:
    """IQM, mean and probability of improvement across seeds (and scenarios) for R_worst and
    R_average (docs/statistics.md): stats.md, stats.csv and one interval figure per metric.
    Several scenarios are normalised by ``bounds``, by default (0, the scenario's mean R_ref over
    the reported runs).

    A configuration with one seed has no interval: it is left out of the statistics and
    ``"skipped"`` says so in one line (also at the top of stats.md). With none left, or runs
    that form no score matrices (a configuration missing on a scenario), no statistics are
    written (earlier ones are removed) and ``"skipped"`` says why."""
    from m2td3.reporting import robust_stats

    kept, few = bootstrappable(records)
    why = f"a bootstrap over seeds needs {robust_stats.MIN_RUNS} or more per configuration"
    skipped = f"left out of the statistics: {', '.join(few)}; {why}" if few else None
    try:
        if not kept:
            raise M2TD3Error(f"every configuration has one seed ({', '.join(few)}); {why}")
        matrices = {
            metric: robust_stats.score_matrices(
                [(r.label, r.scenario, r.seed, getattr(r.summary.last, metric)) for r in kept]
            )
            for metric in ("worst", "average")
        }
    except M2TD3Error as error:
        intervals = [report.figure("intervals", f"R_{m}") for m in ("worst", "average")]
        for stale in (report.stats_md, report.stats_csv, *intervals):
            stale.unlink(missing_ok=True)
        return {"skipped": f"no statistics: {error}"}
    scenarios_seen = sorted({r.scenario for r in kept})
    if bounds is None and len(scenarios_seen) > 1:
        reference = {
            s: float(np.mean([r.summary.last.reference for r in kept if r.scenario == s]))
            for s in scenarios_seen
        }
        bounds = robust_stats.reference_bounds(reference)
    markdown = [f"Left out: {', '.join(few)}; {why}.\n"] if few else []
    rows, figures = [], []
    for metric, (scenarios, scores) in matrices.items():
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
    return {"markdown": "\n".join(markdown), "figures": figures, "skipped": skipped}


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


def parse_bounds(items: list[str] | None) -> dict[str, tuple[float, float]] | None:
    """``SCENARIO=LOW:HIGH`` pairs (``m2td3 report --bounds``) as ``write_report`` takes them."""
    if not items:
        return None
    bounds = {}
    for item in items:
        scenario, sep, pair = item.partition("=")
        low, colon, high = pair.partition(":")
        try:
            bounds[scenario] = (float(low), float(high))
            if not sep or not colon:
                raise ValueError(item)
        except ValueError:
            raise M2TD3Error(f"--bounds takes SCENARIO=LOW:HIGH, got {item!r}") from None
    return bounds
