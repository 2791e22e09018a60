"""Aggregate statistics across seeds and scenarios after Agarwal et al. (2021), via ``rliable``.

For one metric (e.g. R_worst) and each algorithm, a score matrix of shape (runs, scenarios) is
normalised per scenario and summarised by

- the interquartile mean (IQM) and the mean over all runs × scenarios,
- the probability of improvement P(X > Y) for every ordered pair of algorithms,

each with a stratified bootstrap confidence interval (percentile method, 95% by default).

Normalisation: ``normalised = (score - low) / (high - low)`` with a ``(low, high)`` pair per
scenario, ``high > low``. :func:`reference_bounds` builds the default pairs ``(0, reference
return)``. With a single scenario the bounds may be left out and the raw returns are used.

The point estimates are ``rliable.metrics``' own estimators. The bootstrap replicates are drawn
here, with the resampling scheme of ``rliable.library.StratifiedBootstrap`` (runs resampled with
replacement within each scenario, independently per algorithm) and arch's percentile interval,
but vectorised and driven by a local ``numpy.random.Generator``: rliable 1.2's bootstrap draws
from numpy's global random state whatever ``random_state`` it is given, needs ``arch<8``, which
does not import with pandas ≥ 3, and calls SciPy's Mann-Whitney test once per task and replicate.
"""

from __future__ import annotations

import csv
import io
import zlib
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from types import ModuleType
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import ArrayLike
from scipy.stats import trim_mean

from m2td3.errors import M2TD3Error
from m2td3.reporting.tables import markdown_cell
from m2td3.run_folder import statistics as grid_statistics

if TYPE_CHECKING:
    from matplotlib.figure import Figure

    from m2td3.reporting.style import LabelStyle

INSTALL_HINT = "install the extra: pip install 'm2td3[rliable]'"
MIN_REPS = 100
#: Runs per scenario a bootstrap over runs needs.
MIN_RUNS = 2
# Resampled values held at once while bootstrapping (float64: 8 MB per million).
_CHUNK_ELEMENTS = 4_000_000


@dataclass(frozen=True)
class IntervalEstimate:
    """A point estimate and its bootstrap confidence interval [low, high]."""

    value: float
    low: float
    high: float


@dataclass(frozen=True)
class AlgorithmAggregate:
    """IQM and mean of one algorithm over all its runs × scenarios."""

    algorithm: str
    runs: int  # runs (seeds) per scenario
    iqm: IntervalEstimate
    mean: IntervalEstimate


@dataclass(frozen=True)
class ImprovementProbability:
    """P(X > Y): the chance that a run of X beats a run of Y on a scenario (ties count half),
    averaged over scenarios."""

    algorithm_x: str
    algorithm_y: str
    probability: IntervalEstimate


@dataclass(frozen=True)
class RobustStatistics:
    """Everything a table or figure of these statistics needs."""

    metric: str
    scenarios: tuple[str, ...]
    bounds: dict[str, tuple[float, float]] | None  # None: raw scores (one scenario)
    confidence: float
    reps: int
    seed: int
    aggregates: tuple[AlgorithmAggregate, ...]
    improvements: tuple[ImprovementProbability, ...]  # every ordered pair (X, Y), X ≠ Y


def rliable_metrics() -> ModuleType:
    try:
        from rliable import metrics
    except ImportError:
        raise M2TD3Error(
            f"the rliable statistics need the rliable package; {INSTALL_HINT}"
        ) from None
    return metrics


def reference_bounds(reference_returns: Mapping[str, float]) -> dict[str, tuple[float, float]]:
    """The default normalisation: ``(0, reference return)`` per scenario, so 1 means "as good as
    the reference" and 0 means a return of 0."""
    return {scenario: (0.0, float(high)) for scenario, high in reference_returns.items()}


def score_matrices(
    entries: Iterable[tuple[str, str, int, float]],
) -> tuple[list[str], dict[str, np.ndarray]]:
    """Scenarios (sorted) and, per algorithm, its (runs, scenarios) matrix, from
    ``(algorithm, scenario, seed, value)`` entries; rows are ordered by seed in each scenario.

    Every algorithm needs the same number of runs on every scenario (any seeds: the bootstrap
    resamples each scenario's runs on their own, so rows need not pair the same seed)."""
    cells: dict[str, dict[str, dict[int, float]]] = {}
    for algorithm, scenario, seed, value in entries:
        runs = cells.setdefault(algorithm, {}).setdefault(scenario, {})
        if seed in runs:
            raise M2TD3Error(f"two runs of {algorithm} on {scenario} with seed {seed}")
        runs[seed] = float(value)
    if not cells:
        raise M2TD3Error("no runs to aggregate")
    scenarios = sorted({s for per_scenario in cells.values() for s in per_scenario})
    matrices = {}
    for algorithm, per_scenario in sorted(cells.items()):
        missing = [s for s in scenarios if s not in per_scenario]
        if missing:
            raise M2TD3Error(
                f"{algorithm} has no runs on {', '.join(missing)}; aggregates across scenarios "
                "need every algorithm on every scenario"
            )
        counts = {s: len(per_scenario[s]) for s in scenarios}
        if len(set(counts.values())) > 1:
            listed = ", ".join(f"{s}: {n}" for s, n in counts.items())
            raise M2TD3Error(f"{algorithm} needs the same number of runs per scenario ({listed})")
        matrices[algorithm] = np.array(
            [[v for _, v in sorted(per_scenario[s].items())] for s in scenarios]
        ).T
    return scenarios, matrices


def _check_scenarios(scenarios: Sequence[str]) -> tuple[str, ...]:
    scenarios = tuple(scenarios)
    if not scenarios:
        raise M2TD3Error("at least one scenario is needed")
    if len(set(scenarios)) != len(scenarios):
        raise M2TD3Error(f"scenario names must be distinct, got {', '.join(scenarios)}")
    return scenarios


def _check_scores(
    scores: Mapping[str, ArrayLike], scenarios: tuple[str, ...]
) -> dict[str, np.ndarray]:
    if not scores:
        raise M2TD3Error("no algorithm to aggregate")
    checked = {}
    for algorithm, matrix in scores.items():
        matrix = np.asarray(matrix, dtype=float)
        if matrix.ndim != 2 or matrix.shape[1] != len(scenarios):
            raise M2TD3Error(
                f"scores of {algorithm} have shape {matrix.shape}; expected (runs, "
                f"{len(scenarios)}): one column per scenario ({', '.join(scenarios)})"
            )
        if matrix.shape[0] < MIN_RUNS:
            raise M2TD3Error(
                f"{algorithm} has {matrix.shape[0]} run(s) per scenario; a bootstrap over runs "
                f"needs at least {MIN_RUNS}"
            )
        if not np.isfinite(matrix).all():
            raise M2TD3Error(f"scores of {algorithm} contain NaN or infinite values")
        checked[algorithm] = matrix
    return checked


def _check_bounds(
    bounds: Mapping[str, tuple[float, float]] | None, scenarios: tuple[str, ...]
) -> dict[str, tuple[float, float]] | None:
    if bounds is None:
        if len(scenarios) > 1:
            raise M2TD3Error(
                f"raw returns of {len(scenarios)} scenarios are on different scales; give a "
                "(low, high) normalisation pair per scenario, e.g. (0, reference return)"
            )
        return None
    checked = {}
    for scenario in scenarios:
        if scenario not in bounds:
            raise M2TD3Error(f"no normalisation bounds (low, high) for scenario {scenario}")
        pair = np.asarray(bounds[scenario], dtype=float)
        if pair.shape != (2,) or not np.isfinite(pair).all():
            raise M2TD3Error(
                f"normalisation bounds of {scenario} must be two finite numbers (low, high), "
                f"got {bounds[scenario]!r}"
            )
        low, high = float(pair[0]), float(pair[1])
        if not high > low:
            raise M2TD3Error(
                f"normalisation bounds of {scenario} need high > low, got low={low:g}, "
                f"high={high:g}"
            )
        checked[scenario] = (low, high)
    return checked


def normalise_scores(
    scores: Mapping[str, ArrayLike],
    scenarios: Sequence[str],
    bounds: Mapping[str, tuple[float, float]],
) -> dict[str, np.ndarray]:
    """``(score - low) / (high - low)`` column by column, with each scenario's ``(low, high)``."""
    scenarios = _check_scenarios(scenarios)
    checked_bounds = _check_bounds(bounds, scenarios)
    assert checked_bounds is not None
    low = np.array([checked_bounds[s][0] for s in scenarios])
    high = np.array([checked_bounds[s][1] for s in scenarios])
    return {a: (m - low) / (high - low) for a, m in _check_scores(scores, scenarios).items()}


def _generator(seed: int, *labels: str) -> np.random.Generator:
    """A stream per (seed, labels): an algorithm's interval does not depend on which other
    algorithms are in the table, nor on their order."""
    keys = [zlib.crc32(label.encode()) for label in labels]
    return np.random.default_rng(np.random.SeedSequence([seed, *keys]))


def _chunks(reps: int, elements_per_rep: int) -> Iterable[int]:
    size = max(1, _CHUNK_ELEMENTS // max(1, elements_per_rep))
    for start in range(0, reps, size):
        yield min(size, reps - start)


def _resample(matrix: np.ndarray, count: int, rng: np.random.Generator) -> np.ndarray:
    """``count`` stratified resamples, shape (count, runs, scenarios): each cell takes a run
    drawn with replacement from its own scenario's column, as rliable's StratifiedBootstrap."""
    runs, n_scenarios = matrix.shape
    rows = rng.integers(0, runs, size=(count, runs, n_scenarios))
    return matrix[rows, np.arange(n_scenarios)]


def _iqm_and_mean(resampled: np.ndarray) -> np.ndarray:
    """Per replicate, rliable's aggregate_iqm (25% trimmed mean of all runs × scenarios) and
    aggregate_mean (mean of per-scenario means), shape (count, 2)."""
    flat = resampled.reshape(len(resampled), -1)
    return np.stack([trim_mean(flat, 0.25, axis=1), resampled.mean(axis=1).mean(axis=1)], axis=1)


def _improvement(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Per replicate, rliable's probability_of_improvement: the Mann-Whitney U / (n_x n_y) of each
    scenario, i.e. P(x > y) + P(x = y) / 2 over all run pairs, averaged over scenarios.

    x: (count, n_x, scenarios), y: (count, n_y, scenarios)."""
    a, b = x[:, :, None, :], y[:, None, :, :]
    per_scenario = (a > b).mean(axis=(1, 2)) + 0.5 * (a == b).mean(axis=(1, 2))
    return per_scenario.mean(axis=1)


def _interval(replicates: np.ndarray, confidence: float) -> tuple[float, float]:
    """arch's percentile interval: linear-interpolated percentiles (1 ∓ confidence) / 2."""
    tail = 100 * (1 - confidence) / 2
    low, high = np.percentile(replicates, [tail, 100 - tail])
    return float(low), float(high)


def robust_statistics(
    scores: Mapping[str, ArrayLike],
    scenarios: Sequence[str],
    *,
    bounds: Mapping[str, tuple[float, float]] | None = None,
    metric: str = "worst",
    reps: int = 2000,
    confidence: float = 0.95,
    seed: int = 0,
) -> RobustStatistics:
    """IQM, mean and pairwise probability of improvement with stratified bootstrap intervals.

    scores: per algorithm label, a (runs, scenarios) matrix of ``metric`` (columns in the order
    of ``scenarios``; algorithms may have different numbers of runs). bounds: ``(low, high)`` per
    scenario for ``(score - low) / (high - low)``; required with more than one scenario.
    reps: bootstrap replicates (Agarwal et al. use 2000 for probabilities of improvement, rliable
    defaults to 50000). The result is the same for the same inputs and seed."""
    metrics = rliable_metrics()
    scenarios = _check_scenarios(scenarios)
    matrices = _check_scores(scores, scenarios)
    checked_bounds = _check_bounds(bounds, scenarios)
    if isinstance(reps, bool) or not isinstance(reps, int | np.integer) or reps < MIN_REPS:
        raise M2TD3Error(
            f"reps must be an integer ≥ {MIN_REPS} (2000 or more to report), got {reps}"
        )
    if not 0 < confidence < 1:
        raise M2TD3Error(f"confidence must lie strictly between 0 and 1, got {confidence}")
    if isinstance(seed, bool) or not isinstance(seed, int | np.integer) or seed < 0:
        raise M2TD3Error(f"seed must be a non-negative integer, got {seed}")
    if checked_bounds is not None:
        matrices = normalise_scores(matrices, scenarios, checked_bounds)

    aggregates = []
    for algorithm, matrix in matrices.items():
        rng = _generator(seed, algorithm)
        replicates = np.concatenate(
            [_iqm_and_mean(_resample(matrix, n, rng)) for n in _chunks(reps, matrix.size)]
        )
        iqm_low, iqm_high = _interval(replicates[:, 0], confidence)
        mean_low, mean_high = _interval(replicates[:, 1], confidence)
        aggregates.append(
            AlgorithmAggregate(
                algorithm,
                matrix.shape[0],
                IntervalEstimate(float(metrics.aggregate_iqm(matrix)), iqm_low, iqm_high),
                IntervalEstimate(float(metrics.aggregate_mean(matrix)), mean_low, mean_high),
            )
        )

    improvements = []
    labels = list(matrices)
    for i, x_label in enumerate(labels):
        for y_label in labels[i + 1 :]:
            x, y = matrices[x_label], matrices[y_label]
            # One bootstrap per unordered pair; P(Y > X) = 1 - P(X > Y) holds replicate by
            # replicate because ties count half, so the reverse order reuses the replicates.
            # Streams keyed by the unordered pair: the input order changes nothing.
            pair = sorted((x_label, y_label))
            rng_x, rng_y = _generator(seed, *pair, x_label), _generator(seed, *pair, y_label)
            per_rep = (x.shape[0] * y.shape[0] + x.shape[0] + y.shape[0]) * len(scenarios)
            replicates = np.concatenate(
                [
                    _improvement(_resample(x, n, rng_x), _resample(y, n, rng_y))
                    for n in _chunks(reps, per_rep)
                ]
            )
            p_xy = float(metrics.probability_of_improvement(x, y))
            p_yx = float(metrics.probability_of_improvement(y, x))
            improvements.append(
                ImprovementProbability(
                    x_label, y_label, IntervalEstimate(p_xy, *_interval(replicates, confidence))
                )
            )
            improvements.append(
                ImprovementProbability(
                    y_label,
                    x_label,
                    IntervalEstimate(p_yx, *_interval(1 - replicates, confidence)),
                )
            )
    improvements.sort(key=lambda p: (labels.index(p.algorithm_x), labels.index(p.algorithm_y)))
    return RobustStatistics(
        metric=metric,
        scenarios=scenarios,
        bounds=checked_bounds,
        confidence=float(confidence),
        reps=int(reps),
        seed=int(seed),
        aggregates=tuple(aggregates),
        improvements=tuple(improvements),
    )


def _metric_name(metric: str) -> str:
    """``worst`` -> ``R_worst``: the report's name for a grid statistic (other names as given)."""
    known = metric in grid_statistics.NAMES
    return grid_statistics.statistic(metric).label if known else metric


def _score_name(stats: RobustStatistics) -> str:
    """The axis label: ``R_worst (return)`` on raw returns, ``normalised R_worst`` otherwise."""
    name = _metric_name(stats.metric)
    return f"normalised {name}" if stats.bounds is not None else f"{name} (return)"


#: What a run's score is, for the metrics of the report (the one meaning of R_worst).
_PER_RUN = {s.label: s.per_run for s in grid_statistics.BOOTSTRAPPED}


def _description(stats: RobustStatistics) -> str:
    name = _metric_name(stats.metric)
    if stats.bounds is None:
        scores = f"Raw {name} on {stats.scenarios[0]}"
    else:
        pairs = ", ".join(f"{s} ({lo:g}, {hi:g})" for s, (lo, hi) in stats.bounds.items())
        scores = (
            f"{name} normalised as (score − low) / (high − low) over "
            f"{len(stats.scenarios)} scenario{'s' * (len(stats.scenarios) > 1)}, (low, high): "
            f"{pairs}"
        )
    return (
        f"{scores}. {_PER_RUN.get(name, '')}{stats.confidence:.0%} stratified bootstrap "
        f"confidence intervals ({stats.reps} replicates, seed {stats.seed}); runs = runs per "
        "scenario."
    )


def markdown_table(stats: RobustStatistics) -> str:
    """A sentence saying what was computed, the IQM/mean table and the P(X > Y) table."""
    digits = 3 if stats.bounds is not None else 1
    ci = f"[{stats.confidence:.0%} CI]"

    def cell(estimate: IntervalEstimate, places: int) -> str:
        return (
            f"{estimate.value:.{places}f} [{estimate.low:.{places}f}, {estimate.high:.{places}f}]"
        )

    lines = [
        _description(stats),
        "",
        f"| algorithm | runs | IQM {ci} | mean {ci} |",
        "|---|---|---|---|",
    ]
    lines += [
        f"| {markdown_cell(a.algorithm)} | {a.runs} | {cell(a.iqm, digits)} | "
        f"{cell(a.mean, digits)} |"
        for a in stats.aggregates
    ]
    if stats.improvements:
        lines += ["", f"| X | Y | P(X > Y) {ci} |", "|---|---|---|"]
        lines += [
            f"| {markdown_cell(p.algorithm_x)} | {markdown_cell(p.algorithm_y)} | "
            f"{cell(p.probability, 2)} |"
            for p in stats.improvements
        ]
    return "\n".join(lines) + "\n"


CSV_FIELDS = (
    "metric",
    "normalised",
    "statistic",
    "algorithm",
    "versus",
    "runs",
    "value",
    "ci_low",
    "ci_high",
    "confidence",
    "reps",
    "seed",
)


def csv_rows(stats: RobustStatistics) -> list[dict[str, object]]:
    """One row per estimate: statistic iqm / mean (versus empty) or probability_of_improvement
    (algorithm = X, versus = Y, runs = runs of X)."""
    common = {
        "metric": stats.metric,
        "normalised": stats.bounds is not None,
        "confidence": stats.confidence,
        "reps": stats.reps,
        "seed": stats.seed,
    }
    runs = {a.algorithm: a.runs for a in stats.aggregates}
    rows: list[dict[str, object]] = []
    for aggregate in stats.aggregates:
        for statistic, estimate in (("iqm", aggregate.iqm), ("mean", aggregate.mean)):
            rows.append(
                {
                    **common,
                    "statistic": statistic,
                    "algorithm": aggregate.algorithm,
                    "versus": "",
                    "runs": aggregate.runs,
                    "value": estimate.value,
                    "ci_low": estimate.low,
                    "ci_high": estimate.high,
                }
            )
    for pair in stats.improvements:
        rows.append(
            {
                **common,
                "statistic": "probability_of_improvement",
                "algorithm": pair.algorithm_x,
                "versus": pair.algorithm_y,
                "runs": runs[pair.algorithm_x],
                "value": pair.probability.value,
                "ci_low": pair.probability.low,
                "ci_high": pair.probability.high,
            }
        )
    return rows


def csv_table(stats: RobustStatistics) -> str:
    buffer = io.StringIO()
    writer = csv.DictWriter(buffer, fieldnames=CSV_FIELDS, lineterminator="\n")
    writer.writeheader()
    writer.writerows(csv_rows(stats))
    return buffer.getvalue()


def interval_plot(stats: RobustStatistics, styles: dict[str, LabelStyle] | None = None) -> Figure:
    """IQM and mean per algorithm, bars spanning the confidence interval, a tick at the point
    estimate (the layout of rliable's plot_interval_estimates). Rows carry the full
    configuration labels (wrapped) and the colours of ``styles``, the report's style table (by
    default one built from these labels), so a configuration looks as in the report's other
    figures and the figure needs no key from elsewhere. Every point estimate is a diamond in
    its configuration's colour, so a zero-width interval (every run alike) keeps its colour.
    Sized and styled for print."""
    import matplotlib
    from matplotlib.figure import Figure  # Agg canvas, no pyplot state

    from m2td3.reporting.style import MAX_WIDTH, PRINT_STYLE, label_styles, wrapped

    full = [a.algorithm for a in stats.aggregates]
    styles = styles if styles and all(label in styles for label in full) else label_styles(full)
    with matplotlib.rc_context(PRINT_STYLE):
        lines = sum(wrapped(label, 36).count("\n") + 1 for label in full)
        height = 1.0 + 0.1 * len(full) + 0.2 * lines  # wrapped labels keep their rows apart
        figure = Figure(figsize=(MAX_WIDTH, height), layout="constrained")
        axes = figure.subplots(1, 2, sharey=True)
        for ax, statistic in zip(axes, ("iqm", "mean")):
            estimates = [getattr(a, statistic) for a in stats.aggregates]
            ax.barh(
                range(len(full)),
                [e.high - e.low for e in estimates],
                left=[e.low for e in estimates],
                height=0.6,
                color=[styles[label].colour for label in full],
                alpha=0.75,
            )
            for row, estimate in enumerate(estimates):
                ax.vlines(estimate.value, row - 0.3, row + 0.3, color="k")
                # in its colour, visible when the bar has no width (low == high)
                ax.plot(estimate.value, row, marker="D", ms=4.5, ls="none", mec="k", mew=0.6,
                        color=styles[full[row]].colour, zorder=3)  # fmt: skip
            ax.set_title("IQM" if statistic == "iqm" else "mean")
            ax.set_xlabel(_score_name(stats))
            ax.grid(alpha=0.3, axis="x")
            # Bars are sticky at their left ends, so margins() would not pad: set the limits.
            lowest, highest = min(e.low for e in estimates), max(e.high for e in estimates)
            pad = 0.08 * (highest - lowest) if highest > lowest else 0.05 * max(abs(highest), 1.0)
            ax.set_xlim(lowest - pad, highest + pad)
        axes[0].set_yticks(range(len(full)), [wrapped(label, 36) for label in full])
        axes[0].invert_yaxis()  # first algorithm on top, as in the table
        figure.suptitle(
            f"{_score_name(stats)}: {stats.confidence:.0%} stratified bootstrap CIs "
            f"({len(stats.scenarios)} scenario{'s' * (len(stats.scenarios) > 1)})"
        )
    return figure


def interval_caption(stats: RobustStatistics) -> str:
    """What :func:`interval_plot` shows, for captions.md (the labels' key is the report's)."""
    return (
        f"Interval estimates of {_score_name(stats)} per configuration: the IQM (left) and the "
        "mean (right) over runs × scenarios, bars spanning the confidence interval, a tick at "
        f"the point estimate. {_description(stats)} See stats.md for the numbers and "
        "P(X > Y)."
    )


def interval_figure(stats: RobustStatistics, path: Path | str) -> Path:
    """:func:`interval_plot` saved as an image to ``path`` (its suffix names the format)."""
    import matplotlib

    from m2td3.reporting.style import DPI, PRINT_STYLE

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with matplotlib.rc_context(PRINT_STYLE):  # ticks made while drawing take the print sizes
        interval_plot(stats).savefig(path, dpi=DPI)
    return path
