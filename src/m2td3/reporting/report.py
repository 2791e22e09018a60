"""``m2td3 report``: tables (Markdown, CSV), figures (PNG, PDF, SVG) and their captions from
evaluated run folders."""

from __future__ import annotations

import csv
import io
import os
from collections import Counter
from collections.abc import Sequence
from pathlib import Path
from typing import Any, NotRequired, TypedDict, cast

import numpy as np

from m2td3.errors import M2TD3Error
from m2td3.reporting.figures import (
    FigureSet,
    Replicated,
    draw_figures,
    replicated_of,
    save_figures,
    styles_of,
)
from m2td3.reporting.style import LabelStyle, parse_formats
from m2td3.reporting.tables import (
    LeftOut,
    RunRecord,
    adversarial_markdown,
    adversarial_rows,
    aggregate,
    csv_table,
    find_adversarial_runs,
    find_runs,
    markdown_cell,
    markdown_table,
)
from m2td3.run_folder import ReportFolder, exclusive, write_bytes
from m2td3.run_folder.lock import holder_pid
from m2td3.run_folder.statistics import BOOTSTRAPPED, NAMES, STATISTICS, WORST, statistic

#: Beside table.csv: one row per run, with table.csv's column names (docs/evaluation.md).
PER_SEED_CSV = "table_per_seed.csv"
PER_SEED_FIELDS = (
    "scenario", "algorithm", "seed", *NAMES, "step", "worst_omega", "points_per_dim", "episodes",
    "eval_seed", "run",
)  # fmt: skip
#: Beside the figures: what each one shows (docs/evaluation.md).
CAPTIONS = "captions.md"
#: What the numbers of table.md are, under the table.
DEFINITIONS = (
    "".join(f"{s.definition}. " for s in STATISTICS)
    + "Each cell: mean ± standard error over seeds (the value alone with one seed)."
)


class Statistics(TypedDict, total=False):
    """``write_report(..., stats="rliable")["stats"]``: stats.md's text and the interval
    figures, or only ``skipped`` (why nothing was written)."""

    markdown: str
    figures: list[Path]
    skipped: str | None


class Report(TypedDict):
    """What :func:`write_report` returns: the table's ``rows`` (one per scenario ×
    configuration) and ``markdown`` (table.md), the figure files written, a line per figure
    not drawn (``notes``), the Table 9 rows of force-setting runs, the runs left out and why;
    ``stats`` with ``stats="rliable"``."""

    rows: list[dict[str, Any]]
    markdown: str
    figures: list[Path]
    notes: list[str]
    out_dir: Path
    #: Lines about the data a reader must know (train seeds with identical returns).
    warnings: list[str]
    adversarial_rows: list[dict[str, Any]]
    left_out: list[LeftOut]
    stats: NotRequired[Statistics]


def write_report(
    paths: Sequence[str | os.PathLike[str]],
    out_dir: str | os.PathLike[str],
    stats: str | None = None,
    bounds: dict[str, tuple[float, float]] | None = None,
    reps: int = 2000,
    include_unfinished: bool = False,
    formats: str | Sequence[str] = "png",
) -> Report:
    """Grid-evaluated runs give table.md/csv, table_per_seed.csv, the figures (in each of
    ``formats``: png, pdf, svg, or several, e.g. ``"png,pdf"``) and captions.md; force-setting
    runs with an adversarial estimate give table9.md/csv (the seed's Table 9 layout). Runs that
    could not be reported are listed under the table with the reason; figures with nothing to
    show are not drawn, one line each in ``"notes"``. Every run is reported at its own last
    checkpoint; unfinished runs are left out unless ``include_unfinished``."""
    out_dir = Path(out_dir)
    folders = [Path(p) for p in paths]
    chosen = parse_formats(formats)
    if stats not in (None, "rliable"):
        raise M2TD3Error(f"--stats takes rliable, got {stats!r}")
    if out_dir.exists() and not out_dir.is_dir():
        raise M2TD3Error(f"--out {out_dir} is a file; give a folder for the report")
    records, left_out = find_runs(folders, include_unfinished)
    if stats == "rliable":
        from m2td3.reporting.robust_stats import rliable_metrics

        rliable_metrics()  # a missing package is one line before any work
    folder = ReportFolder(out_dir)
    with exclusive(folder.lock_file, "report folder"):
        # A report that opened the lock file just before the last one removed it holds a lock
        # on a file no longer in the folder; the PID in the folder's file is then not its own.
        if holder_pid(folder.lock_file) != os.getpid():
            raise M2TD3Error(f"report folder {out_dir} is in use by another process; try again")
        try:
            styles = styles_of(records)
            replicated = replicated_of(records)
            result = _write(folders, out_dir, records, left_out, chosen, styles, replicated)
            captions = result.pop("captions")
            if stats == "rliable" and records:
                result["stats"] = write_robust_statistics(
                    records, folder, bounds, reps, chosen, styles, replicated
                )
                captions.captions += result["stats"].pop("captions", [])
            if records:
                write_bytes(out_dir / CAPTIONS, captions_markdown(captions, styles).encode())
            return cast(Report, result)
        finally:
            # No report leaves its lock behind (a stale .lock among the figures). It is removed
            # while still held; a report that opened it just before fails the check above.
            folder.lock_file.unlink(missing_ok=True)


def bootstrappable(records: list) -> tuple[list, list[str]]:
    """The records of configurations with at least two seeds on each scenario they ran (what a
    bootstrap over seeds needs), and for each other configuration why it is left out."""
    from m2td3.reporting.robust_stats import MIN_RUNS

    seeds = Counter((r.label, r.scenario) for r in records)
    few = {label: (scenario, n) for (label, scenario), n in sorted(seeds.items()) if n < MIN_RUNS}
    reasons = [f"{label} ({n} seed on {scenario})" for label, (scenario, n) in few.items()]
    return [r for r in records if r.label not in few], reasons


def write_robust_statistics(
    records: list[RunRecord],
    report: ReportFolder,
    bounds: dict[str, tuple[float, float]] | None,
    reps: int,
    formats: Sequence[str] = ("png",),
    styles: dict[str, LabelStyle] | None = None,
    replicated: Replicated | None = None,
) -> dict[str, Any]:
    """IQM, mean and probability of improvement across seeds (and scenarios) for R_worst and
    R_average (the statistics run_folder/statistics.py describes per run; docs/statistics.md):
    stats.md, stats.csv and one interval figure per metric (in each of ``formats``, drawn with
    the report's ``styles``; ``"captions"`` for captions.md).
    Several scenarios are normalised by ``bounds``, by default (0, the scenario's mean R_ref over
    the reported runs). Train seeds that are not independent runs (``replicated``) are said so
    at the top of stats.md and in stats.csv's ``warning`` column of their configuration: the
    bootstrap would treat them as independent.

    A configuration with one seed has no interval: it is left out of the statistics and
    ``"skipped"`` says so in one line (also at the top of stats.md). With none left, or runs
    that form no score matrices (a configuration missing on a scenario), no statistics are
    written (earlier ones are removed) and ``"skipped"`` says why."""
    from m2td3.reporting import robust_stats
    from m2td3.reporting.style import FORMATS, save_figure

    styles = styles or styles_of(records)
    kept, few = bootstrappable(records)
    why = f"a bootstrap over seeds needs {robust_stats.MIN_RUNS} or more per configuration"
    skipped = f"left out of the statistics: {', '.join(few)}; {why}" if few else None
    bootstrapped = tuple(s.name for s in BOOTSTRAPPED)
    stems = {s.name: report.root / f"intervals_{s.label}" for s in BOOTSTRAPPED}
    try:
        if not kept:
            raise M2TD3Error(f"every configuration has one seed ({', '.join(few)}); {why}")
        matrices = {
            metric: robust_stats.score_matrices(
                [(r.label, r.scenario, r.seed, r.evaluation.last.statistics[metric]) for r in kept]
            )
            for metric in bootstrapped
        }
    except M2TD3Error as error:
        intervals = [stem.with_name(f"{stem.name}.{f}") for stem in stems.values() for f in FORMATS]
        for stale in (report.stats_md, report.stats_csv, *intervals):
            stale.unlink(missing_ok=True)
        return {"skipped": f"no statistics: {error}"}
    scenarios_seen = sorted({r.scenario for r in kept})
    if bounds is None and len(scenarios_seen) > 1:
        reference = {
            s: float(np.mean([r.evaluation.last.reference for r in kept if r.scenario == s]))
            for s in scenarios_seen
        }
        bounds = robust_stats.reference_bounds(reference)
    markdown = [f"Left out: {', '.join(few)}; {why}.\n"] if few else []
    replicated = replicated_of(records) if replicated is None else replicated
    kept_labels = {r.label for r in kept}
    notes = [n for n in replicated.values() if n.label in kept_labels]
    markdown += [
        f"- {n.line()}; the bootstrap below resamples them as independent runs\n" for n in notes
    ]
    rows, figures, captions = [], [], []
    for metric, (scenarios, scores) in matrices.items():
        result = robust_stats.robust_statistics(
            scores, scenarios, bounds=bounds if len(scenarios) > 1 else None, metric=metric,
            reps=reps,
        )  # fmt: skip
        markdown.append(robust_stats.markdown_table(result))
        rows.append(robust_stats.csv_table(result))
        paths = save_figure(robust_stats.interval_plot(result, styles), stems[metric], formats)
        for stale_format in set(FORMATS) - set(formats):  # an earlier report's, of other numbers
            stems[metric].with_name(f"{stems[metric].name}.{stale_format}").unlink(missing_ok=True)
        figures += paths
        captions.append((paths, robust_stats.interval_caption(result)))
    write_bytes(report.stats_md, "\n".join(markdown).encode())
    header, *body = rows[0].splitlines(keepends=True)
    csv_text = header + "".join(body) + "".join(r.split("\n", 1)[1] for r in rows[1:])
    write_bytes(report.stats_csv, _with_warnings(csv_text, notes).encode())
    return {
        "markdown": "\n".join(markdown),
        "figures": figures,
        "skipped": skipped,
        "captions": captions,
    }


def _with_warnings(csv_text: str, notes: list[Any], key: str = "algorithm") -> str:
    """``csv_text`` with a ``warning`` column: on each row of a configuration whose train seeds
    are not independent runs, which seeds and why (table.md's warning, in a cell)."""
    by_label: dict[str, list[str]] = {}
    for note in notes:
        by_label.setdefault(note.label, []).append(f"{note.scenario}: {note.short}")
    rows = list(csv.DictReader(io.StringIO(csv_text)))
    if not rows:
        return csv_text
    buffer = io.StringIO()
    writer = csv.DictWriter(buffer, fieldnames=[*rows[0], "warning"], lineterminator="\n")
    writer.writeheader()
    for row in rows:
        warning = by_label.get(row[key], [])
        if "scenario" in row:  # a table row: its own scenario's warning only
            warning = [w for w in warning if w.startswith(f"{row['scenario']}: ")]
        writer.writerow({**row, "warning": "; ".join(warning)})
    return buffer.getvalue()


def per_seed_csv(records: list[RunRecord]) -> str:
    """One row per run at the checkpoint reported, with table.csv's column names: grouped by
    (scenario, algorithm), the mean of ``worst`` is table.csv's ``worst``, and so on. ``seed``
    is the training seed, ``eval_seed`` the evaluation episodes' seed; ``worst_omega`` the
    run's worst grid point, its values separated by spaces."""
    buffer = io.StringIO()
    writer = csv.DictWriter(buffer, fieldnames=PER_SEED_FIELDS, lineterminator="\n")
    writer.writeheader()
    for r in sorted(records, key=lambda r: (r.scenario, r.label, r.seed)):
        last = r.evaluation.last
        writer.writerow(
            {
                "scenario": r.scenario,
                "algorithm": r.label,
                "seed": r.seed,
                **last.statistics,
                "step": last.step,
                "worst_omega": " ".join(f"{v:g}" for v in last.worst_omega),
                "points_per_dim": last.points_per_dim,
                "episodes": last.episodes,
                "eval_seed": last.seed,
                "run": str(r.run_dir),
            }
        )
    return buffer.getvalue()


def captions_markdown(figures: FigureSet, styles: dict[str, LabelStyle]) -> str:
    """captions.md: what every figure of the report shows, the key from its short labels to the
    configurations (with their colours, the same in every figure), the figures not drawn."""
    lines = [
        "# Figures of this report",
        "",
        "Captions of the figures in this folder (`m2td3 report`), one section per figure. "
        f"{statistic(WORST).definition}; every figure and table of the report uses this one "
        "definition. " + " ".join(f"{s.definition}." for s in STATISTICS if s.name != WORST),
        "",
        "## Labels",
        "",
        "Each configuration has one colour and line in every figure, whatever else the report "
        "holds (dashed: a policy evaluated with `m2td3 evaluate --policy`); configurations of "
        "one algorithm share its colour and differ in marker. Legends give the full labels; "
        "the short label names a heat map's panel and a figure's file.",
        "",
        "| label | colour | configuration |",
        "|---|---|---|",
        *(
            f"| {markdown_cell(s.short)} | {s.colour} | {markdown_cell(label)} |"
            for label, s in styles.items()
        ),
    ]
    for paths, caption in figures.captions:
        files = ", ".join(f"`{p.name}`" for p in paths)
        lines += ["", f"## {paths[0].stem}", "", f"Files: {files}.", "", caption]
    if figures.notes:
        lines += ["", "## Not drawn", "", *(f"- {note}" for note in figures.notes)]
    return "\n".join(lines) + "\n"


def _write(
    paths: list[Path],
    out_dir: Path,
    records: list[RunRecord],
    left_out: list[Any],
    formats: tuple[str, ...],
    styles: dict[str, LabelStyle],
    replicated: Replicated | None = None,
) -> dict[str, Any]:
    """Every table and figure made first, in memory, then written: a run or figure that fails
    leaves no half-written report (each file is atomic as well)."""
    report = ReportFolder(out_dir)
    rows = aggregate(records)
    replicated = replicated_of(records) if replicated is None else replicated
    markdown = markdown_table(rows) + f"\n{DEFINITIONS}\n" if rows else ""
    warnings = [note.line() for note in replicated.values()]
    if warnings:
        markdown += "\n" + "".join(f"- {line}\n" for line in warnings)
    if left_out:
        markdown += "\nLeft out:\n\n" + "".join(
            f"- {item.run_dir}: {item.reason}\n" for item in left_out
        )
    drawn = draw_figures(records, styles, replicated) if rows else []
    adversarial = adversarial_rows(find_adversarial_runs(paths)[0])
    files: list[tuple[Path, str]] = []
    if rows:
        table_csv = _with_warnings(csv_table(rows), list(replicated.values()))
        files += [(report.table_md, markdown), (report.table_csv, table_csv),
                  (out_dir / PER_SEED_CSV, per_seed_csv(records))]  # fmt: skip
    if adversarial:
        files += [(report.table9_md, adversarial_markdown(adversarial)),
                  (report.table9_csv, csv_table(adversarial, ("reference", "worst")))]  # fmt: skip
    for path, text in files:
        write_bytes(path, text.encode())
    figures = save_figures(drawn, out_dir, formats) if rows else FigureSet()
    return {
        "rows": rows,
        "markdown": markdown,
        "figures": figures.paths,
        "notes": figures.notes,
        "warnings": warnings,
        "captions": figures,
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
