"""Results as a terminal shows them: the scenario table, the worst-case table of a report or
the demo, and the lines of one evaluation. Rich renderables and plain strings, printed by the
command line; labels are escaped, so ``m2td3 [start_steps=200]`` is text, not rich markup."""

from __future__ import annotations

import codecs
from collections.abc import Iterable
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from rich.markup import escape
from rich.table import Table

from m2td3.reporting.tables import cell
from m2td3.run_folder import ReportFolder, RunFolder, read_config
from m2td3.run_folder.statistics import STATISTICS, statistics_text
from m2td3.run_folder.summary import EvaluationSummary
from m2td3.scenarios import SCENARIOS, Scenario, registered_scenarios, scenario_from_text
from m2td3.scenarios.backends import results_apart

if TYPE_CHECKING:
    from m2td3.reporting.report import Report


def scenario_table(
    scenarios: Iterable[Scenario] | None = None,
    title: str = "Uncertainty scenarios (seed Table 4, Gymnasium MuJoCo v5)",
) -> Table:
    """Every scenario (the package's, or those given): dimension, parameters, bounds,
    reference values, training budget."""
    table = Table(title=title)
    for column in ("scenario", "base env", "dim", "parameters", "bounds", "reference", "budget"):
        table.add_column(column)
    for scenario in SCENARIOS.values() if scenarios is None else scenarios:
        omega = scenario.uncertainty_set
        table.add_row(
            scenario.name,
            scenario.base_env_id,
            str(scenario.dim),
            "\n".join(omega.names),
            "\n".join(f"[{lo:g}, {hi:g}]" for lo, hi in zip(omega.low, omega.high)),
            "\n".join(f"{r:.4g}" for r in omega.reference),
            f"{scenario.budget_steps:,}",
        )
    return table


def scenario_tables(yours: Iterable[str] = ()) -> list[Table]:
    """``m2td3 scenarios``' tables: the package's scenarios, then the user scenarios registered
    in this process, apart from the paper's: those named in ``yours`` (FILE.json or MODULE:NAME,
    read and registered first) and any their modules register."""
    for text in yours:
        scenario_from_text(text)
    tables = [scenario_table()]
    if registered := registered_scenarios():
        tables.append(scenario_table(registered.values(), "Your scenarios (registered here)"))
    return tables


def results_table(title: str, rows: list[dict[str, Any]]) -> Table:
    """The worst-case table (R_worst, R_average, R_ref, each statistic of
    run_folder/statistics.py, as mean ± s.e. over seeds)."""
    table = Table(title=title)
    for column in ("scenario", "algorithm", "seeds", *(s.label for s in STATISTICS)):
        table.add_column(column)
    for row in rows:
        table.add_row(
            row["scenario"],
            escape(row["algorithm"]),  # a label such as "m2td3 [omega_input=normalized]"
            str(row["seeds"]),
            *(cell(row[s.name], row[s.name + "_se"], s.fmt) for s in STATISTICS),
        )
    return table


def candidates_table(
    steps: int, names: tuple[str, ...], candidates: np.ndarray, probabilities: np.ndarray
) -> Table:
    """M2TD3's learned candidates ω̂_k (one row each, by parameter) with their frequencies."""
    table = Table(title=f"Worst-case candidates ω̂_k after {steps:,} steps")
    for column in ("k", *names, "p_k"):
        table.add_column(column)
    for k, (omega_hat, p_k) in enumerate(zip(candidates, probabilities)):
        table.add_row(str(k), *(f"{v:.3f}" for v in omega_hat), f"{p_k:.3f}")
    return table


#: What the terminal shows of a result, in order: each a rich renderable (a table, or text) and
#: whether it wraps softly (long notes and lines naming files are never cut into columns).
Shown = list[tuple[Any, bool]]


def trained_lines(trained: Any) -> list[str]:
    """``m2td3 train``'s lines for training's result (a ``TrainResult``, not imported: the
    reporting floor does not import training's): the run's algorithm, scenario, steps, episodes
    and env-steps/s with its folder; or, for a list of them (``--seeds``), one line per seed."""
    if isinstance(trained, list):
        return [f"{one.steps:,} steps, {one.episodes} episodes -> {one.run_dir}" for one in trained]
    config = read_config(RunFolder(trained.run_dir))
    return [
        f"{config.algorithm} on {config.scenario}: {trained.steps:,} steps, {trained.episodes} "
        f"episodes, {trained.steps_per_second:.0f} env-steps/s -> {trained.run_dir}"
    ]


def report_output(result: Report, out: Path) -> Shown:
    """``m2td3 report``'s output for :func:`~m2td3.reporting.report.write_report`'s ``result``
    written into ``out``: the table and where its files are, the force setting's table, the
    runs left out (with why), the warnings and notes, the statistics or why they were skipped.
    Labels such as ``m2td3 [start_steps=200]`` are escaped: text, not rich markup."""
    files = ReportFolder(out)
    shown: Shown = []
    if result["rows"]:
        shown += [(results_table("Avg ± s.e. over seeds (last checkpoint)", result["rows"]), False),
                  (f"tables: {files.table_md}, {files.table_csv}", False),
                  (f"figures ({len(result['figures'])}): {out}/", False)]  # fmt: skip
    if result["adversarial_rows"]:
        where = f"force-setting table: {files.table9_md}, {files.table9_csv}"
        shown += [(escape(files.table9_md.read_text()), False), (where, False)]
    shown += [(escape(f"left out {item.run_dir}: {item.reason}"), False)
              for item in result["left_out"]]  # fmt: skip
    # pseudo-replication warnings; the notes of figures skipped
    shown += [(escape(note), True) for note in [*result["warnings"], *result["notes"]]]
    stats = result.get("stats")
    if stats and "markdown" in stats:
        shown += [(escape(stats["markdown"]), False),
                  (f"statistics: {files.stats_md}, {files.stats_csv}", False)]  # fmt: skip
    if stats and stats["skipped"]:
        shown.append((escape(f"--stats rliable: {stats['skipped']}"), True))
    return shown


def demo_output(made: Any, episodes: int) -> Shown:
    """``m2td3 demo``'s output for its result ``made`` (the demo workflow's ``DemoResult``): the
    candidates' table, the worst-case table of the grid, the figures and the run folder."""
    title = (
        f"Worst-case evaluation: {made.n_points}-point grid of Ω ({made.points_per_dim} per "
        f"dimension) × {episodes} episodes"
    )
    trained = made.trained
    candidates = candidates_table(
        trained.steps, made.parameter_names, made.candidates, made.probabilities
    )
    figures = ", ".join(str(p) for p in made.report["figures"])
    folder = f"run folder: {trained.run_dir} ({trained.steps_per_second:.0f} env-steps/s)"
    return [(candidates, False), (results_table(title, made.report["rows"]), False),
            (f"figures: {figures}", False), (folder, False)]  # fmt: skip


def evaluation_lines(summary: EvaluationSummary, search: bool) -> list[str]:
    """One evaluation's last checkpoint (and its search, when asked for), as rich text."""
    last = summary.last
    lines = [
        f"{escape(summary.algorithm)} on {summary.scenario} (seed {summary.seed}), step "
        f"{last.step:,}: {statistics_text(last.statistics, last.worst_omega)}"
    ]
    if results_apart(last.backend):
        lines.append(
            f"  on the {last.backend} backend (approximate physics; kept apart from native "
            "results, docs/scenarios.md)"
        )
    if last.adaptive is not None:
        a = last.adaptive
        lines.append(
            f"  adaptive (δ = {a['delta']:g}): {a['episodes_run']:,} of {a['episodes_full']:,} "
            f"grid episodes run ({a['saved']:.0%} saved); R_average ± {a['average_se']:.1f} "
            "(s.e. from the episodes run); R_worst and its ω are the full protocol's unless a "
            "bound failed"
        )
    if search and summary.search:
        found = summary.search
        verdict = "lower than" if found["improved_on_grid"] else "not lower than"
        lines.append(
            f"  search ({found['method']}, {found['evaluations']} evaluations): lowest "
            f"{found['best_value']:.1f} at ω = {np.round(found['best_omega'], 4).tolist()}, "
            f"{verdict} the grid's worst {found['start_value']:.1f}"
        )
    return lines


def attack_line(result: dict[str, Any]) -> str:
    """The force setting's worst case of one checkpoint (``m2td3 evaluate --adversary``)."""
    return (
        f"{result['algorithm']} on {result['scenario']} (seed {result['seed']}), step "
        f"{result['checkpoint']:,}: reference {result['reference']:.1f}, worst case "
        f"{result['worst']:.1f} over {result['repeats']} attacks"
    )


def failure_lines(result: Any) -> list[str]:
    """The sweep's failed jobs (a ``workflows.sweep.SweepResult``), each with its error's end."""
    return [
        f"[red]failed[/] {status.job['scenario']} {status.job['algorithm']} "
        f"seed {status.job['seed']} after {status.attempts} attempts:\n{status.error}"
        for status in result.statuses
        if status.status == "failed"
    ]


#: What the project's own symbols become on a terminal that cannot show them.
PLAIN = {"ω": "omega", "Ω": "Omega", "μ": "mu", "ξ": "xi", "σ": "sigma", "Σ": "Sigma",
         "±": "+/-", "×": "x", "≤": "<=", "≥": ">=", "→": "->", "…": "...", "–": "-", "—": "-",
         "̂": "^"}  # fmt: skip


def _plain(error: UnicodeError) -> tuple[str, int]:
    if not isinstance(error, UnicodeEncodeError):
        raise error
    text = error.object[error.start : error.end]
    return "".join(PLAIN.get(c, "?") for c in text), error.end


def degrade_unencodable(stream: Any) -> None:
    """A stream whose encoding cannot show ω (``PYTHONIOENCODING=ascii``, an old console)
    writes ``omega`` instead (``?`` for anything else), never a UnicodeEncodeError after the
    work is done."""
    encoding = getattr(stream, "encoding", None) or "ascii"
    try:
        "ωΩ±×".encode(encoding)
    except (UnicodeEncodeError, LookupError):
        codecs.register_error("m2td3-plain", _plain)
        if hasattr(stream, "reconfigure"):
            stream.reconfigure(errors="m2td3-plain")
