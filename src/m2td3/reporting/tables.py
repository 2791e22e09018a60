"""Tables: per scenario × algorithm, avg ± s.e. over seeds of R_worst, R_average and R_ref (every
statistic of run_folder/statistics.py)."""

from __future__ import annotations

import csv
import io
import math
from collections import defaultdict
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from m2td3.errors import M2TD3Error
from m2td3.run_folder import RunFolder, TrainConfig, read_config, run_folders
from m2td3.run_folder.files import read_json, read_json_object
from m2td3.run_folder.statistics import STATISTICS
from m2td3.run_folder.summary import METRICS, CurvePoint, EvaluationSummary
from m2td3.scenarios import get_scenario
from m2td3.scenarios.backends import evaluation_backends, results_apart
from m2td3.scenarios.protocol import PAPER
from m2td3.scenarios.registry import record_scenario

#: Evaluation settings a table row states when they are not the protocol's (docs/evaluation.md).
PROTOCOL = PAPER.settings()


@dataclass
class RunRecord:
    """What a report needs of one evaluated run."""

    run: RunFolder
    scenario: str
    algorithm: str
    seed: int
    #: The evaluation summary (its ``last``: the checkpoint reported), or for the adversarial
    #: setting the attack's summary (reference, worst).
    summary: EvaluationSummary | dict[str, Any]
    label: str = ""  # the row it belongs to: algorithm plus whatever differs from the defaults
    config: TrainConfig | None = None  # None: a policy evaluated with `evaluate --policy`

    @property
    def run_dir(self) -> Path:
        return self.run.root

    @property
    def evaluation(self) -> EvaluationSummary:
        """The evaluation summary of a robust-setting record (a report of evaluations)."""
        if not isinstance(self.summary, EvaluationSummary):
            raise TypeError(f"{self.run_dir}: an attack's record, not an evaluation's")
        return self.summary

    @property
    def attack(self) -> dict[str, Any]:
        """The attack's summary of an adversarial-setting record (reference, worst)."""
        if isinstance(self.summary, EvaluationSummary):
            raise TypeError(f"{self.run_dir}: an evaluation's record, not an attack's")
        return self.summary


@dataclass
class LeftOut:
    run_dir: Path
    reason: str


def configuration_label(config: TrainConfig, evaluation: CurvePoint | None) -> str:
    """The algorithm, then every way the run differs from its defaults: preset, hyperparameters
    that differ from the preset's, a budget other than the scenario's, evaluation settings other
    than the protocol's. Runs with the same label (and scenario) form one table row."""
    default = TrainConfig.create(config.scenario, config.algorithm, preset=config.preset)
    label = config.algorithm
    if config.preset != "paper":
        label += f" ({config.preset})"
    changed = [
        f"{name.removeprefix('hyperparameters.')}={_value(config, name)}"
        for name in default.differences(config)
        if name.startswith("hyperparameters.")
    ]
    if changed:
        label += f" [{', '.join(changed)}]"
    notes = []
    if config.steps != get_scenario(config.scenario).budget_steps:
        notes.append(f"{_steps(config.steps)} steps")
    if config.protagonist:
        notes.append(f"against {config.protagonist}")
    notes += (
        [_evaluation_note(evaluation).removeprefix(", ")] if _evaluation_note(evaluation) else []
    )
    return label + (f", {', '.join(notes)}" if notes else "")


def _evaluation_note(evaluation: CurvePoint | None) -> str:
    """``, eval 2 pts × 1 ep, eval seed 0`` when the settings are not the protocol's (the seed
    named as the evaluation's, not to be read as a training seed)."""
    if evaluation is None:
        return ""
    settings = evaluation.settings()
    # an adaptive evaluation is its own row: its R_average is an estimate (docs/evaluation.md)
    adaptive = ""
    if evaluation.adaptive is not None:
        adaptive = f", adaptive δ={evaluation.adaptive['delta']:g}"
        if evaluation.adaptive.get("bound", "own") != "neighbours":  # saved by an older version
            adaptive += f" ({evaluation.adaptive.get('bound', 'own')} bound)"
    if results_apart(evaluation.backend):  # approximate physics: a row of its own
        adaptive += f", {evaluation.backend} backend"
    if settings == PROTOCOL:
        return adaptive
    return (
        f", eval {settings['points_per_dim']} pts × {settings['episodes']} ep, "
        f"eval seed {settings['seed']}{adaptive}"
    )


def _value(config: TrainConfig, name: str) -> str:
    value = getattr(config.hyperparameters, name.removeprefix("hyperparameters."))
    return ",".join(map(str, value)) if isinstance(value, tuple) else str(value)


def _steps(steps: int) -> str:
    if steps % 1_000_000 == 0:
        return f"{steps // 1_000_000}M"
    return f"{steps // 1000}k" if steps % 1000 == 0 else f"{steps:,}"


def collect(
    paths: list[Path], kind: str, include_unfinished: bool = False
) -> tuple[list[RunRecord], list[LeftOut]]:
    """Runs among ``paths`` with an evaluation (``kind="evaluation"``) or adversarial summary,
    labelled by configuration; runs that cannot be reported are returned with the reason. Two
    runs of one seed in one row are never averaged: the first (by path) is kept.

    A grid-evaluated run is reported at its own last checkpoint, whatever the latest
    ``evaluate`` call chose (``summary.last`` is replaced by that checkpoint's point, and a run
    whose last checkpoint is not evaluated is left out). An unfinished run is left out, or with
    ``include_unfinished`` reported in a row of its own labelled with the step it reached."""
    records, left_out = [], []
    unreadable: list[tuple[Path, str]] = []
    found = run_folders(paths, unreadable)
    # A folder that could not be searched is listed with the runs left out, not silently
    # dropped: a run inside it is missing from the table.
    left_out += [LeftOut(folder, reason) for folder, reason in unreadable]
    for run in _backend_views(found, kind):
        summary_path = run.evaluation_summary if kind == "evaluation" else run.adversarial_summary
        if not summary_path.exists():
            continue
        try:
            if kind == "evaluation":
                summary = EvaluationSummary.read(summary_path)
                evaluation = summary.last
            else:
                summary = read_json(summary_path, f"{kind} summary")
                _check_attack_numbers(summary, summary_path)
                evaluation = None
            if run.is_external():
                external = read_json_object(
                    run.external, "external policy record", {"label": str, "scenario": str}
                )
                if "scenario_definition" in external:  # a user scenario, rebuilt from it
                    record_scenario(external["scenario_definition"], str(run.external))
                train_seed = external.get("train_seed", 0)  # records before --train-seed: 0
                if isinstance(train_seed, bool) or not isinstance(train_seed, int):
                    raise M2TD3Error(f"corrupt external policy record {run.external}: train_seed")
                _check_external_scenario(external["scenario"], summary, run.external)
                label = external["label"] + _evaluation_note(evaluation)
                record = RunRecord(
                    run, external["scenario"], external["label"], train_seed, summary, label
                )
            else:
                config = read_config(run)
                running = not run.finished() and run.in_use()
                if kind == "evaluation":
                    summary = summary.with_last(_run_last_point(run, config, summary, running))
                    evaluation = summary.last
                label = configuration_label(config, evaluation)
                if running:
                    reached = max(run.recorded_policy_steps(), default=0)
                    shown = evaluation.step if evaluation else reached
                    if not include_unfinished:
                        raise M2TD3Error(
                            f"running: training at step {reached:,} of {config.steps:,}, "
                            f"evaluated at step {shown:,} (never averaged with finished runs); "
                            "give --include-unfinished to report it in a row of its own"
                        )
                    label += f", running, step {shown:,} of {config.steps:,}"
                elif not run.finished():
                    reached = evaluation.step if evaluation else max(run.policy_steps(), default=0)
                    if not include_unfinished:
                        raise M2TD3Error(
                            f"unfinished: trained to step {reached:,} of {config.steps:,} (never "
                            "averaged with finished runs); resume it with `m2td3 train --resume "
                            f"{run.root}`, or give --include-unfinished to report it in a row of "
                            "its own"
                        )
                    label += f", unfinished at step {reached:,} of {config.steps:,}"
                record = RunRecord(
                    run, config.scenario, config.algorithm, config.seed, summary, label, config
                )
        except M2TD3Error as error:
            left_out.append(LeftOut(run.root, str(error)))
            continue
        records.append(record)
    seen: dict[tuple[str, str, int], Path] = {}
    kept = []
    for record in records:
        key = (record.scenario, record.label, record.seed)
        if key in seen:
            left_out.append(
                LeftOut(
                    record.run_dir,
                    f"a second run of seed {record.seed} in one row (kept {seen[key]})",
                )
            )
            continue
        seen[key] = record.run_dir
        kept.append(record)
    return kept, left_out


def _check_external_scenario(scenario: str, summary: Any, record: Path) -> None:
    """An external record's scenario, checked before it names anything (a figure's file, a
    table row): one we know, and the one its evaluation summary holds. A crafted record
    (``"../../../x"``) is then one line naming its file, and the run is left out."""
    try:
        get_scenario(scenario)
    except M2TD3Error as error:
        raise M2TD3Error(f"corrupt external policy record {record}: {error}") from None
    evaluated = getattr(summary, "scenario", scenario)
    if evaluated != scenario:
        raise M2TD3Error(
            f"corrupt external policy record {record}: scenario {scenario!r}, but its "
            f"evaluation summary is of {evaluated!r}"
        )


def _backend_views(runs: list[RunFolder], kind: str) -> list[RunFolder]:
    """Each run, and for the grid evaluation each run as evaluated on each backend whose
    results are kept apart (``evaluation-mjx/`` for mjx): a row of its own, never averaged with
    native results."""
    if kind != "evaluation":
        return runs
    apart = [name for name in evaluation_backends() if results_apart(name)]
    return [view for run in runs for view in (run, *(run.on_backend(name) for name in apart))]


def run_last_checkpoint(run: RunFolder, config: TrainConfig) -> int | None:
    """The run's own last checkpoint: the latest policy file within its ``steps`` (a finished
    run whose checkpoint files were removed: its final step), None when there is none."""
    steps = [s for s in run.policy_steps() if s <= config.steps]
    if steps:
        return steps[-1]
    return config.steps if run.finished() else None


def _run_last_point(
    run: RunFolder, config: TrainConfig, summary: EvaluationSummary, running: bool = False
) -> CurvePoint:
    """The learning-curve point of the run's last checkpoint, or an error saying it is missing
    (or was computed from another policy file than the one the manifest records). A run that
    is still training is shown at its latest evaluated checkpoint among those it finished."""
    if running:
        recorded = set(run.recorded_policy_steps())
        last = max((c.step for c in summary.checkpoints if c.step in recorded), default=None)
        if last is None:
            reached = max(recorded, default=0)
            raise M2TD3Error(
                f"running: training at step {reached:,} of {config.steps:,}; none of its finished "
                f"checkpoints is evaluated yet (`m2td3 evaluate {run.root}` may run beside it)"
            )
    else:
        last = run_last_checkpoint(run, config)
    if last is None:
        raise M2TD3Error("no policy checkpoint yet")
    points = [c for c in summary.checkpoints or (summary.last,) if c.step == last]
    if not points:
        raise M2TD3Error(
            f"its last checkpoint (step {last:,}) is not evaluated (the evaluation summary holds "
            f"step {summary.last.step}); run `m2td3 evaluate {run.root} --checkpoints last`"
        )
    point = points[-1]
    manifest = run.manifest() if run.manifest_file.exists() else {}
    recorded_sha256 = manifest.get(run.key(run.policy(last)))
    if recorded_sha256 is not None and point.policy_sha256 != recorded_sha256:
        raise M2TD3Error(
            f"the evaluation of step {last:,} was computed from another policy file than the "
            f"run's; run `m2td3 evaluate {run.root} --checkpoints last` again"
        )
    return point


def _check_attack_numbers(summary: Any, path: Path) -> None:
    names = ("reference", "worst")
    if not isinstance(summary, dict) or not all(
        isinstance(summary.get(m), int | float) and not isinstance(summary.get(m), bool)
        for m in names
    ):
        raise M2TD3Error(f"corrupt adversarial summary {path}: {', '.join(names)} must be numbers")


def _rows(
    records: list[RunRecord], metrics: tuple[str, ...], value: Callable[[RunRecord, str], float]
) -> list[dict[str, Any]]:
    """One row per (scenario, configuration label): the number of seeds and mean ± s.e."""
    groups: dict[tuple[str, str], list[RunRecord]] = defaultdict(list)
    for record in records:
        groups[(record.scenario, record.label)].append(record)
    rows = []
    for (scenario, label), group in sorted(groups.items()):
        row: dict[str, Any] = {"scenario": scenario, "algorithm": label, "seeds": len(group)}
        for metric in metrics:
            row[metric], row[f"{metric}_se"] = mean_and_standard_error(
                [value(r, metric) for r in group]
            )
        rows.append(row)
    return rows


def adversarial_rows(records: list[RunRecord]) -> list[dict[str, Any]]:
    """The seed's Table 9: per environment × method, reference and worst case, avg ± s.e."""
    return _rows(records, ("reference", "worst"), lambda r, m: r.attack[m])


def adversarial_markdown(rows: list[dict[str, Any]]) -> str:
    """Table 9 layout: one block per environment, methods as columns."""
    methods = sorted({r["algorithm"] for r in rows})
    lines = []
    for scenario in sorted({r["scenario"] for r in rows}):
        cells = {r["algorithm"]: r for r in rows if r["scenario"] == scenario}
        lines += [
            f"**{markdown_cell(scenario)}**",
            "",
            "| | " + " | ".join(map(markdown_cell, methods)) + " |",
            "|---|" + "---|" * len(methods),
        ]
        for metric, label in (("reference", "reference"), ("worst", "worst-case")):
            values = [
                cell(cells[m][metric], cells[m][metric + "_se"]) if m in cells else "–"
                for m in methods
            ]
            lines.append(f"| {label} | " + " | ".join(values) + " |")
        lines.append("")
    return "\n".join(lines)


def find_runs(
    paths: list[Path], include_unfinished: bool = False
) -> tuple[list[RunRecord], list[LeftOut]]:
    """Grid-evaluated runs and external evaluations under ``paths`` (run folders, or folders
    holding them at any depth: :func:`~m2td3.run_folder.run_folders`)."""
    records, left_out = collect(paths, "evaluation", include_unfinished)
    adversarial, _ = collect(paths, "adversarial")
    if not records and not adversarial:
        where = ", ".join(map(str, paths))
        if left_out:  # say why, not only that nothing was found
            first = left_out[0]
            more = f" (and {len(left_out) - 1} more left out)" if len(left_out) > 1 else ""
            raise M2TD3Error(
                f"no evaluated run under {where} can be reported: {first.run_dir}: "
                f"{first.reason}{more}"
            )
        raise M2TD3Error(f"no evaluated run under {where}; run `m2td3 evaluate` first")
    return records, left_out


def find_adversarial_runs(paths: list[Path]) -> tuple[list[RunRecord], list[LeftOut]]:
    """Runs among ``paths`` with an adversarial worst-case estimate (force setting)."""
    return collect(paths, "adversarial")


def mean_and_standard_error(values: list[float]) -> tuple[float, float]:
    """Mean and standard error (sample std / √n); NaN for a single value (n ≥ 2 is needed)."""
    array = np.asarray(values, float)
    if array.size < 2:
        return float(array.mean()), float("nan")
    return float(array.mean()), float(array.std(ddof=1) / np.sqrt(array.size))


def cell(value: float, se: float, fmt: str = ".1f") -> str:
    """``mean ± s.e.``, or the value alone when there is one seed (no standard error), each in
    the print format ``fmt`` (a statistic's own)."""
    return f"{value:{fmt}}" if math.isnan(se) else f"{value:{fmt}} ± {se:{fmt}}"


#: A recorded policy hash that names no policy (hand-made summaries, records before hashes).
_NO_HASH = {"", "0" * 64}


@dataclass(frozen=True)
class Replication:
    """Train seeds of one table row that are not independent runs: ``same_policy`` when their
    recorded checkpoint SHA-256 hashes are equal (one model counted as several seeds), else
    runs with identical per-episode returns and no hash to tell whether they are one policy
    (a factory that ignores its ``train_seed``, or policies whose every episode reaches the
    step limit)."""

    scenario: str
    label: str
    seeds: tuple[int, ...]
    same_policy: bool
    sha256: str = ""  # the shared checkpoint hash, when same_policy

    @property
    def seeds_text(self) -> str:
        return f"{', '.join(map(str, self.seeds[:-1]))} and {self.seeds[-1]}"

    @property
    def short(self) -> str:
        """A few words for a legend or a CSV cell."""
        seeds = ", ".join(map(str, self.seeds))
        return f"seeds {seeds}: " + ("one policy" if self.same_policy else "identical returns")

    def line(self) -> str:
        where = f"warning: {self.label} on {self.scenario}: train seeds {self.seeds_text}"
        if self.same_policy:
            return (
                f"{where} were evaluated from the same checkpoint (SHA-256 {self.sha256[:12]}…): "
                f"one model counted as {len(self.seeds)} seeds, so the mean ± s.e. over seeds is "
                "not over independent runs. Each seed must be its own trained model "
                "(docs/evaluation.md)"
            )
        return (
            f"{where} have identical per-episode returns, and no checkpoint hash tells whether "
            "they are one policy (an external policy's hash is its source file's); identical "
            "returns also arise from different policies whose every episode ends alike. If one "
            "policy was evaluated under several seeds, the mean ± s.e. over seeds is not over "
            "independent runs: each seed must be its own trained model (docs/evaluation.md)"
        )


def _policy_hash(record: RunRecord) -> str | None:
    """The checkpoint SHA-256 a trained run's evaluation recorded; None for an external policy
    (its recorded hash is its source file's, the same for every train seed) or none recorded."""
    if record.config is None or isinstance(record.summary, dict):
        return None
    digest = record.summary.last.policy_sha256
    return None if digest in _NO_HASH else digest


def pseudo_replications(records: list[RunRecord]) -> list[Replication]:
    """Train seeds of one row that are not independent runs, one :class:`Replication` each.
    Where the evaluations recorded the checkpoints' SHA-256, the hashes decide: equal hashes
    are one policy, different hashes are different policies whatever their returns (two seeds
    trained apart whose actors saturate return alike). Where a hash is missing, identical
    per-episode returns on the grid, bit for bit, are named as what they are: identical
    returns, not proof of one policy."""
    from m2td3.run_folder.grid import GridEvaluation

    groups: dict[tuple[str, str], list[tuple[int, str | None, np.ndarray | None]]] = {}
    for r in sorted(records, key=lambda r: r.seed):
        digest = _policy_hash(r)
        returns = None
        if digest is None:
            try:
                grid = GridEvaluation.load(r.run.grid(r.evaluation.last.step))
                returns = np.concatenate([grid.returns.ravel(), grid.reference_returns.ravel()])
            except M2TD3Error:
                pass  # no grid file to compare (the summary alone): nothing to say
        groups.setdefault((r.scenario, r.label), []).append((r.seed, digest, returns))
    found = []
    for (scenario, label), seeds in sorted(groups.items(), key=lambda item: item[0]):
        matched: set[int] = set()
        for i, (seed, digest, returns) in enumerate(seeds):
            if seed in matched:
                continue
            same_policy = [
                other
                for other, theirs, _ in seeds[i + 1 :]
                if digest is not None and theirs == digest
            ]
            identical = [
                other
                for other, theirs, values in seeds[i + 1 :]
                if (digest is None or theirs is None)
                and returns is not None
                and values is not None
                and np.array_equal(values, returns)
            ]
            if same_policy:
                matched.update(same_policy)
                found.append(
                    Replication(scenario, label, (seed, *same_policy), True, digest or "")
                )
            elif identical:
                matched.update(identical)
                found.append(Replication(scenario, label, (seed, *identical), False))
    return found


def identical_seeds(records: list[RunRecord]) -> list[str]:
    """The warning line of each :class:`Replication` among ``records`` (table.md's, the
    command line's)."""
    return [replication.line() for replication in pseudo_replications(records)]


def aggregate(records: list[RunRecord]) -> list[dict[str, Any]]:
    """One row per (scenario, algorithm): n seeds and mean ± s.e. at the last checkpoint."""
    return _rows(records, METRICS, lambda r, m: r.evaluation.last.statistics[m])


def markdown_cell(text: object) -> str:
    r"""``text`` as one Markdown table cell. A ``|`` (a label such as ``sb3|td3``) would end
    the cell and shift every number one column, so it becomes ``\|``; a backslash is doubled
    first, or one already before a ``|`` (``a\|b``) would give ``a\\|b``: an escaped backslash,
    then a bare ``|``. A line break, which would end the row, becomes a space."""
    text = str(text).replace("\\", "\\\\").replace("|", "\\|")
    return " ".join(text.splitlines())


def markdown_table(rows: list[dict[str, Any]]) -> str:
    lines = [
        "| scenario | algorithm | seeds | " + " | ".join(s.label for s in STATISTICS) + " |",
        "|---" * (3 + len(STATISTICS)) + "|",
    ]
    for row in rows:
        cells = [cell(row[s.name], row[f"{s.name}_se"], s.fmt) for s in STATISTICS]
        lines.append(
            f"| {markdown_cell(row['scenario'])} | {markdown_cell(row['algorithm'])} | "
            f"{row['seeds']} | " + " | ".join(cells) + " |"
        )
    return "\n".join(lines) + "\n"


def csv_table(rows: list[dict[str, Any]], metrics: tuple[str, ...] = METRICS) -> str:
    buffer = io.StringIO()
    fields = ["scenario", "algorithm", "seeds", *(f for m in metrics for f in (m, f"{m}_se"))]
    writer = csv.DictWriter(buffer, fieldnames=fields, lineterminator="\n")
    writer.writeheader()
    writer.writerows(rows)
    return buffer.getvalue()
