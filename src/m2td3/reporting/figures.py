"""Figures: learning curves (seed Fig. 2-3), R(μ, ω) over Ω (Fig. 4-6), ω̂_k and R(μ, ω) per ω
value over training (Fig. 7).

Sized for print (style.py): at most 7.2 in wide with 7-8 pt text. Every figure draws each
configuration with the report's one style table (its short label, colour and line), keeps its
legend outside the axes, and carries no caption: what a figure shows, the key from short labels
to configurations and the definitions of its numbers are written beside it, in captions.md. A
figure with nothing to show is not drawn; a :class:`Skip` says why in one line.
"""

from __future__ import annotations

import functools
import math
from collections import Counter, defaultdict
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, ParamSpec, TypeVar, cast

import matplotlib
import numpy as np
from matplotlib.axis import Axis
from matplotlib.cm import ScalarMappable
from matplotlib.colors import BoundaryNorm, ListedColormap
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from matplotlib.ticker import MaxNLocator

from m2td3.reporting.style import (
    FORMATS,
    MAX_WIDTH,
    PRINT_STYLE,
    R_WORST_SHORT,
    RETURN,
    LabelStyle,
    file_slug,
    label_styles,
    save_figure,
    wrapped,
)
from m2td3.reporting.tables import Replication, RunRecord, pseudo_replications
from m2td3.run_folder import ReportFolder, read_metrics
from m2td3.run_folder.grid import GridEvaluation
from m2td3.run_folder.statistics import WORST, statistic
from m2td3.scenarios import get_scenario

#: Grid values are the ticks of an ω axis up to this many points; more get round numbers.
GRID_TICKS = 6
ONE_CHECKPOINT = "1 checkpoint"
SHARED_SCALE = "one colour scale for all panels"
#: A seed's worst grid point: a white star edged in black, visible on any colour of the map.
WORST_MARKER: dict[str, Any] = {
    "marker": "*",
    "ms": 10,
    "mfc": "white",
    "mec": "black",
    "mew": 1.1,
    "ls": "none",
}
#: The horizontal line at a configuration's R_worst (the table's number).
R_WORST_LINE: dict[str, Any] = {"ls": ":", "lw": 1.0}
SEED_WORST = "a seed's worst ω"
R_WORST_MEAN = statistic(WORST).label
#: The model's reference ω (a grey dash-dot line, a plus on a heat map) and R_ref there.
REFERENCE_OMEGA = "reference ω"
REFERENCE_LINE: dict[str, Any] = {"color": "0.45", "ls": "-", "lw": 0.8}
REFERENCE_MARKER: dict[str, Any] = {
    "marker": "P",
    "ms": 8,
    "mfc": "black",
    "mec": "white",
    "mew": 1,
    "ls": "none",
}
R_REF_LINE: dict[str, Any] = {"ls": "-.", "lw": 1.0}
R_REF_MEAN = statistic("reference").label
#: The statistics the learning curves draw against training steps, left and right.
CURVES = (statistic(WORST), statistic("average"))
#: What a parameter's value is measured in (MuJoCo's units: SI), by the parameter's kind.
UNITS = {"mass": "kg", "friction": "dimensionless"}
#: The legend's words for a configuration whose train seeds are not independent runs.
NOT_INDEPENDENT = "not independent"


@dataclass
class Drawn:
    """A figure and what captions.md says of it; ``stem``: its file name without the format."""

    stem: str
    figure: Figure
    caption: str


@dataclass
class Skip:
    """A figure not drawn: ``note``, one line saying why; ``stems``, the files it would have
    had (an earlier report's are removed, so no stale figure stays beside the new ones)."""

    note: str
    stems: tuple[str, ...] = ()


@dataclass
class FigureSet:
    """What :func:`report_figures` wrote: the files, a caption per figure, the notes."""

    paths: list[Path] = field(default_factory=list)
    captions: list[tuple[list[Path], str]] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)


_P = ParamSpec("_P")
_R = TypeVar("_R")


def _print_style(function: Callable[_P, _R]) -> Callable[_P, _R]:
    @functools.wraps(function)
    def styled(*args: _P.args, **kwargs: _P.kwargs) -> _R:
        with matplotlib.rc_context(PRINT_STYLE):
            return function(*args, **kwargs)

    return styled


def _by_scenario(records: list[RunRecord]) -> dict[str, dict[str, list[RunRecord]]]:
    groups: dict[str, dict[str, list[RunRecord]]] = defaultdict(lambda: defaultdict(list))
    for record in records:
        groups[record.scenario][record.label].append(record)
    return groups


def styles_of(records: list[RunRecord]) -> dict[str, LabelStyle]:
    """The report's style table: one short label, colour and line per configuration label."""
    return label_styles([r.label for r in records], [r.label for r in records if r.config is None])


def _styles(
    configurations: dict[str, list[RunRecord]], styles: dict[str, LabelStyle] | None
) -> dict[str, LabelStyle]:
    return styles or styles_of([r for group in configurations.values() for r in group])


Replicated = dict[tuple[str, str], Replication]


def replicated_of(records: list[RunRecord]) -> Replicated:
    """(scenario, label) -> the row's :class:`Replication`: train seeds that are not
    independent runs (one per row: the first the table names)."""
    found: Replicated = {}
    for replication in pseudo_replications(records):
        found.setdefault((replication.scenario, replication.label), replication)
    return found


def _replicated(
    configurations: dict[str, list[RunRecord]], replicated: Replicated | None
) -> Replicated:
    if replicated is not None:
        return replicated
    return replicated_of([r for group in configurations.values() for r in group])


def _count(
    group: list[RunRecord], scenario: str, label: str, replicated: Replicated, extra: str = ""
) -> str:
    """``(n=2)``, or for seeds that are not independent runs ``(n=2, not independent: seeds
    0, 1: identical returns)``: never drawn as if they were."""
    note = replicated.get((scenario, label))
    shown = f", {NOT_INDEPENDENT}: {note.short}" if note else ""
    return f"(n={len(group)}{extra}{shown})"


def parameter_label(scenario: str, j: int) -> str:
    """An ω axis's label: the parameter's name and its unit (``torso mass (kg)``, ``world
    friction (dimensionless)``, a force's ``N``)."""
    info = get_scenario(scenario)
    name = info.uncertainty_set.names[j]
    parameters = getattr(info, "parameters", None)
    unit = UNITS.get(parameters[j].kind, "") if parameters else "N"  # a force scenario's ω
    return f"{name} ({unit})" if unit else name


def _ordered(labels: Any, styles: dict[str, LabelStyle]) -> list[str]:
    """Labels in the style table's order, so legends list configurations alike everywhere."""
    order = list(styles)
    return sorted(labels, key=order.index)


def _legend_below(fig: Figure, handles: list[Any], labels: list[str]) -> None:
    """One legend for the figure, under its axes (constrained layout makes room): never on
    the data. As many columns as fit the figure's width (at 7 pt, about 0.06 in a character
    plus the handle), so no entry is cut at the edges."""
    width = fig.get_size_inches()[0]
    entry = 0.06 * max(len(label) for label in labels) + 0.6
    columns = max(1, min(len(labels), 4, int(width // entry)))
    fig.legend(handles, labels, loc="outside lower center", ncol=columns, frameon=False)


# -- Ω axes --------------------------------------------------------------------------------------
def cell_edges(values: np.ndarray, low: float, high: float) -> np.ndarray:
    """Edges of the cells around grid values: midway between neighbours, the outer ones at Ω's
    bounds. The grid's ends are the bounds, so the outer cells are half as wide and the map
    covers Ω exactly, never values outside it (a negative mass)."""
    values = np.asarray(values, float)
    return np.concatenate([[low], (values[1:] + values[:-1]) / 2, [high]])


def omega_ticks(values: np.ndarray, low: float, high: float) -> tuple[list[float], list[str]]:
    """Ticks of an ω axis: the grid values when there are few of them, else round numbers
    inside Ω (never a tick outside the bounds, as a value of no grid point)."""
    if len(values) <= GRID_TICKS:
        ticks = [float(v) for v in values]
    else:
        found = MaxNLocator(nbins=6, steps=[1, 2, 2.5, 5, 10]).tick_values(low, high)
        rounded = [round(float(t), 12) for t in found]  # 3.0000000000000004 is 3
        ticks = [t for t in rounded if low <= t <= high]
    return ticks, [f"{t:.3g}" for t in ticks]


def grid_value_ticks(values: np.ndarray) -> tuple[list[float], list[str]]:
    """A colour bar's ticks: one at every grid value, the centre of its colour cell, so no tick
    falls between two colours; labels on every other one when there are more than
    :data:`GRID_TICKS` (the ends always labelled)."""
    ticks = [float(v) for v in values]
    step = 1 if len(ticks) <= GRID_TICKS else 2
    labels = [
        f"{t:.3g}" if i % step == 0 or i == len(ticks) - 1 else "" for i, t in enumerate(ticks)
    ]
    if step > 1 and len(ticks) % 2 == 0:  # the last labelled and its neighbour: one label
        labels[-2] = ""
    return ticks, labels


def omega_axis(axis: Axis, values: np.ndarray, low: float, high: float) -> None:
    """An ω axis: limits at Ω's bounds, ticks by :func:`omega_ticks`."""
    if axis is axis.axes.xaxis:
        axis.axes.set_xlim(low, high)
    else:
        axis.axes.set_ylim(low, high)
    axis.set_ticks(*omega_ticks(values, low, high))


def _grid_shape(grid: GridEvaluation, scenario: str) -> tuple[list[np.ndarray], tuple[int, ...]]:
    omega_set = get_scenario(scenario).uncertainty_set
    points = int(grid.points_per_dim)
    return omega_set.grid_axes(points), (points,) * omega_set.dim


# -- learning curves -----------------------------------------------------------------------------
def _band(
    ax: Any, x: Any, values: np.ndarray, style: LabelStyle, label: str, independent: bool = True
) -> Line2D:
    """Mean ± s.e. over seeds (rows of ``values``), markers at the checkpoints; one checkpoint is
    a marker with an error bar (a band of one point would be invisible). Seeds that are not
    independent runs (``independent=False``: one policy, or identical returns) get the mean
    alone: a standard error over copies would claim a precision that is not there. Markers
    are never clipped, so a point at an axis's end (Ω's bound) is drawn whole."""
    mean = values.mean(axis=0)
    se = values.std(axis=0, ddof=1) / np.sqrt(len(values)) if len(values) > 1 else 0 * mean
    (line,) = ax.plot(
        x,
        mean,
        marker=style.marker,
        ms=3.5,
        color=style.colour,
        ls=style.linestyle,
        lw=1.3,
        label=label,
        clip_on=False,
    )
    if not independent:
        return line
    if len(x) == 1:
        ax.errorbar(x, mean, yerr=se, color=style.colour, capsize=3, ls="none")
    else:
        ax.fill_between(x, mean - se, mean + se, color=style.colour, alpha=0.2, lw=0)
    return line


def _points(record: RunRecord) -> list[Any]:
    """The record's evaluated checkpoints up to the one reported, with its settings (a point
    of other settings is another experiment)."""
    last = record.evaluation.last
    return [
        c
        for c in record.evaluation.checkpoints
        if c.step <= last.step and c.settings() == last.settings()
    ] or [last]


def _common_steps(group: list[RunRecord]) -> list[int]:
    return sorted(set.intersection(*({c.step for c in _points(r)} for r in group)))


def _is_level(group: list[RunRecord]) -> bool:
    """Policies evaluated from elsewhere at no training step (``evaluate --policy`` without a
    step): a level, not a point at step 0."""
    return all(r.config is None and {c.step for c in _points(r)} == {0} for r in group)


def _metric_values(group: list[RunRecord], steps: list[int], metric: str) -> np.ndarray:
    by_step = [{c.step: c for c in _points(r)} for r in group]
    return np.array([[points[s].statistics[metric] for s in steps] for points in by_step])


@_print_style
def learning_curve_figure(
    scenario: str,
    configurations: dict[str, list[RunRecord]],
    styles: dict[str, LabelStyle] | None = None,
    replicated: Replicated | None = None,
) -> Drawn | Skip:
    """R_worst and R_average against training steps, mean ± s.e. over seeds, one line per
    configuration, its legend entry the full configuration label. A policy evaluated from
    elsewhere at no step is a dashed horizontal line at its value, not a point at step 0; a
    scenario with only such policies has no step axis to draw: a :class:`Skip`. Seeds that are
    not independent runs (``replicated``) are drawn without a band and said so in the legend."""
    styles = _styles(configurations, styles)
    replicated = _replicated(configurations, replicated)
    stem = f"learning_curves_{scenario}"
    levels = [a for a, group in configurations.items() if _is_level(group)]
    curves = {a: _common_steps(g) for a, g in configurations.items() if a not in levels}
    curves = {a: steps for a, steps in curves.items() if steps}
    if not curves:
        return Skip(
            f"{stem}: not drawn: only policies evaluated with `evaluate --policy` at no training "
            "step, so no steps to draw against (their numbers are in table.md)",
            (stem,),
        )
    fig = Figure(figsize=(MAX_WIDTH, 3.0), layout="constrained")
    axes = fig.subplots(1, 2)
    handles, names = [], []
    single = []
    for label in _ordered([*curves, *levels], styles):
        style, group = styles[label], configurations[label]
        for ax, metric in zip(axes, (s.name for s in CURVES)):
            independent = (scenario, label) not in replicated
            if label in curves:
                steps = curves[label]
                values = _metric_values(group, steps, metric)
                line = _band(ax, steps, values, style, style.short, independent)
            else:
                value = float(np.mean([r.evaluation.last.statistics[metric] for r in group]))
                line = ax.axhline(value, color=style.colour, ls=style.linestyle, lw=1.3)
        if label in curves:
            one = f", {ONE_CHECKPOINT}" if len(curves[label]) == 1 else ""
            names.append(f"{style.legend} {_count(group, scenario, label, replicated, one)}")
            single += [style.short] if one else []
        else:
            count = _count(group, scenario, label, replicated, ", external")
            names.append(f"{style.legend} {count}")
        handles.append(line)
    last = max(max(steps) for steps in curves.values())
    for ax, curve in zip(axes, CURVES):
        ax.set_xlabel("environment steps")
        ax.set_ylabel(f"{curve.label} {RETURN}")
        ax.set_xlim(0, max(last, 1) * 1.04)  # from step 0: a lone checkpoint sits at its step
        ax.grid(alpha=0.3)
        ax.ticklabel_format(axis="x", style="sci", scilimits=(-3, 4))
    fig.suptitle(f"{scenario}: learning curves")
    _legend_below(fig, handles, names)
    caption = [
        f"Learning curves on {scenario}: {CURVES[0].label} (left) and {CURVES[1].label} (right) "
        "of each "
        "evaluated checkpoint against environment steps. Lines: mean over training seeds (n in "
        f"the legend); bands: ± standard error. {R_WORST_SHORT}."
    ]
    shown = [a for a in configurations if (scenario, a) in replicated]
    if shown:
        caption.append(
            f"No band for {', '.join(styles[a].short for a in shown)}: its train seeds are "
            f"{NOT_INDEPENDENT} runs (the legend says which; table.md's warning says why)."
        )
    if levels:
        caption.append(
            "Dashed horizontal lines: policies evaluated with `m2td3 evaluate --policy` (not "
            "trained here), at the mean over their train seeds."
        )
    unshared = [styles[a].short for a in configurations if a not in curves and a not in levels]
    if unshared:
        caption.append(f"Not drawn: {', '.join(unshared)} (its seeds share no checkpoint).")
    if single:
        caption.append(
            f"{', '.join(single)}: one evaluated checkpoint, a point with its standard error "
            "(`m2td3 evaluate RUN --checkpoints all` evaluates every checkpoint)."
        )
    return Drawn(stem, fig, " ".join(caption))


# -- the return over Ω ---------------------------------------------------------------------------
def _last_grids(group: list[RunRecord]) -> list[GridEvaluation]:
    """The last checkpoint's grid of each run that still has it (cached grids may be deleted)."""
    grids = []
    for record in group:
        path = record.run.grid(record.evaluation.last.step)
        if path.with_suffix(".json").exists():
            grids.append(GridEvaluation.load(path))
    return grids


@dataclass
class _Landscape:
    """R(μ, ω) of one configuration's seeds at their last checkpoint."""

    axes: list[np.ndarray]  # the grid values of each dimension
    shape: tuple[int, ...]
    returns: np.ndarray  # (seeds, grid points)
    worst: np.ndarray  # (seeds,): each seed's R_worst, the grid's own (as the summary's)
    worst_index: list[int]  # each seed's worst grid point
    seeds: int  # runs in the row (some may have lost their grid)
    reference: np.ndarray  # (seeds,): each seed's R_ref, the return at the reference ω

    @property
    def mean(self) -> np.ndarray:
        return self.returns.mean(axis=0).reshape(self.shape)

    @property
    def r_worst(self) -> float:
        """The table's R_worst: the mean over seeds of each seed's minimum over the grid."""
        return float(self.worst.mean())

    @property
    def r_ref(self) -> float:
        """The table's R_ref: the mean over seeds of each seed's return at the reference ω."""
        return float(self.reference.mean())

    def seed_worst(self) -> list[tuple[int, ...]]:
        """Each seed's worst grid point (index per dimension), in seed order."""
        return [tuple(int(i) for i in np.unravel_index(p, self.shape)) for p in self.worst_index]

    def title(self, short: str) -> str:
        runs = len(self.returns)
        missing = f", {runs} of {self.seeds} seeds" if runs < self.seeds else ""
        worst = statistic(WORST).text(self.r_worst)
        return f"{short}: {worst}{missing}\n{statistic('reference').text(self.r_ref)}"


def _landscapes(scenario: str, configurations: dict[str, list[RunRecord]]) -> dict[str, _Landscape]:
    found = {}
    for label, group in configurations.items():
        grids = _last_grids(group)
        if grids:
            axes, shape = _grid_shape(grids[0], scenario)
            returns = np.array([g.point_means for g in grids])
            worst = np.array([g.worst for g in grids])
            index = [g.worst_index for g in grids]
            reference = np.array([g.reference for g in grids])
            found[label] = _Landscape(axes, shape, returns, worst, index, len(group), reference)
    return found


def _marks_legend(reference_inside: bool) -> tuple[list[Any], list[str]]:
    """The legend's entries for the marks every landscape carries: a seed's worst ω, R_worst,
    R_ref and (where it lies in Ω) the reference ω."""
    star = Line2D([], [], **{**WORST_MARKER, "mec": "0.2"})
    handles = [star, Line2D([], [], color="0.2", **R_WORST_LINE)]
    handles.append(Line2D([], [], color="0.2", **R_REF_LINE))
    names = [SEED_WORST, R_WORST_MEAN, R_REF_MEAN]
    if reference_inside:
        handles.append(Line2D([], [], **REFERENCE_LINE))
        names.append(REFERENCE_OMEGA)
    return handles, names


def _reference_on_axis(ax: Any, value: float, low: float, high: float, axis: str = "x") -> str:
    """The reference ω's value on one parameter's axis: a grey line where it lies in Ω; else
    nothing is drawn and the returned words go into the axis's label (the seed's Hopper-2
    reference torso mass is above Ω), "" when the line was drawn."""
    if low <= value <= high:
        (ax.axvline if axis == "x" else ax.axhline)(value, **REFERENCE_LINE, zorder=1)
        return ""
    return f"; ref. {value:.3g} {'above' if value > high else 'below'} Ω"


def _tick_room(ax: Any) -> None:
    """Tick labels moved off Ω's corners, where a star or the reference mark sits whole."""
    ax.tick_params(pad=5)


@_print_style
def omega_landscape_figure(
    scenario: str,
    configurations: dict[str, list[RunRecord]],
    styles: dict[str, LabelStyle] | None = None,
    replicated: Replicated | None = None,
) -> Drawn | Skip:
    """R(μ, ω) over Ω per configuration (mean over seeds), each seed's worst grid point marked,
    the reference ω and R_ref marked: curves for 1-D Ω, heat maps on one shared colour scale for
    2-D (cells bounded by Ω), slices for 3-D. Every "R_worst" is the table's: the mean over
    seeds of each seed's minimum. Parameter axes carry their units; markers at Ω's bounds are
    drawn whole (never clipped)."""
    styles = _styles(configurations, styles)
    replicated = _replicated(configurations, replicated)
    stem = f"omega_landscape_{scenario}"
    omega_set = get_scenario(scenario).uncertainty_set
    maps = _landscapes(scenario, configurations)
    if not maps:
        return Skip(
            f"{stem}: not drawn: no run has the grid of its last checkpoint (evaluation/grid_*)",
            (stem,),
        )
    names = _ordered(maps, styles)
    low, high, reference = omega_set.low, omega_set.high, omega_set.reference
    inside = [bool(low[j] <= reference[j] <= high[j]) for j in range(omega_set.dim)]
    definition = (
        f"{R_WORST_SHORT}; it is at most the lowest value of the mean over seeds, "
        "since each seed's minimum may lie at another ω. R_ref: the return at the model's "
        "reference ω (" + ", ".join(f"{n} {r:.4g}" for n, r in zip(omega_set.names, reference))
        + "), the mean over seeds."
    )
    outside = [omega_set.names[j] for j in range(omega_set.dim) if not inside[j]]
    if outside:
        definition += (
            f" The reference {', '.join(outside)} lies outside Ω: its axis's label says so."
        )

    def legend_name(a: str) -> str:
        return f"{styles[a].legend} {_count(configurations[a], scenario, a, replicated)}"

    if omega_set.dim == 1:
        fig = Figure(figsize=(MAX_WIDTH * 0.75, 3.2), layout="constrained")
        ax = fig.subplots()
        handles = []
        for a in names:
            land, style = maps[a], styles[a]
            x = land.axes[0]
            independent = (scenario, a) not in replicated
            handles.append(_band(ax, x, land.returns, style, style.short, independent))
            ax.axhline(land.r_worst, color=style.colour, **R_WORST_LINE)
            ax.axhline(land.r_ref, color=style.colour, **R_REF_LINE)
            for seed_worst, (i,) in zip(land.worst, land.seed_worst()):
                ax.plot(
                    x[i],
                    seed_worst,
                    **{**WORST_MARKER, "mec": style.colour},
                    clip_on=False,
                    zorder=5,
                )
        omega_axis(ax.xaxis, x, low[0], high[0])
        note = _reference_on_axis(ax, reference[0], low[0], high[0])
        _tick_room(ax)
        ax.set_xlabel(parameter_label(scenario, 0) + note)
        ax.set_ylabel(f"R(μ, ω) {RETURN}")
        ax.grid(alpha=0.3)
        extra, extra_names = _marks_legend(inside[0])
        _legend_below(fig, [*handles, *extra], [legend_name(a) for a in names] + extra_names)
        caption = (
            f"R(μ, ω) over Ω on {scenario} at each run's last checkpoint: lines, the mean over "
            "seeds at each grid value of "
            f"{omega_set.names[0]}; bands, ± standard error; stars, each seed's worst grid point "
            "(its own minimum); dotted lines, R_worst; dash-dotted lines, R_ref; the grey line, "
            "the reference ω. " + definition
        )
    elif omega_set.dim == 2:
        low_value = min(float(maps[a].mean.min()) for a in names)
        high_value = max(float(maps[a].mean.max()) for a in names)
        cols = min(len(names), 3)
        rows = math.ceil(len(names) / cols)
        entries = [f"{styles[a].short}: {legend_name(a)}" for a in names]
        key_lines = sum(e.count("\n") + 1 for e in entries) + 3  # and the marks' entries
        fig = Figure(
            figsize=(min(MAX_WIDTH, 2.3 * cols + 0.9), 2.3 * rows + 0.5 + 0.15 * key_lines),
            layout="constrained",
        )
        axs = fig.subplots(rows, cols, squeeze=False)
        mesh = None
        for ax, a in zip(axs.flat, names):
            land = maps[a]
            x, y = land.axes
            mesh = ax.pcolormesh(
                cell_edges(x, low[0], high[0]),
                cell_edges(y, low[1], high[1]),
                land.mean.T,  # rows: the second parameter (y)
                vmin=low_value,
                vmax=high_value,
                shading="flat",
            )
            for i, j in sorted(set(land.seed_worst())):
                ax.plot(x[i], y[j], **WORST_MARKER, clip_on=False, zorder=5)
            notes = ["", ""]
            if all(inside):
                ax.plot(*reference, **REFERENCE_MARKER, clip_on=False, zorder=6)
            else:
                notes[0] = _reference_on_axis(ax, reference[0], low[0], high[0], "x")
                notes[1] = _reference_on_axis(ax, reference[1], low[1], high[1], "y")
            omega_axis(ax.xaxis, x, low[0], high[0])
            omega_axis(ax.yaxis, y, low[1], high[1])
            _tick_room(ax)
            ax.set_title(land.title(styles[a].short))
            ax.set_xlabel(parameter_label(scenario, 0))
            ax.set_ylabel(parameter_label(scenario, 1))
        for ax in list(axs.flat)[len(names) :]:
            ax.set_visible(False)
        assert mesh is not None, "a heat map has a panel per configuration"
        bar = fig.colorbar(mesh, ax=axs, shrink=0.9, aspect=25)
        bar.set_label(f"R(μ, ω), mean over seeds {RETURN}")
        # The key from each panel's short title to its configuration, in the figure itself.
        star_handle = Line2D([], [], **WORST_MARKER)
        keys = [Line2D([], [], ls="none") for _ in names]
        marks = [star_handle, *([Line2D([], [], **REFERENCE_MARKER)] if all(inside) else [])]
        mark_names = [SEED_WORST, *([REFERENCE_OMEGA] if all(inside) else [])]
        if any(inside) and not all(inside):  # a grey line: the parameter inside Ω
            marks.append(Line2D([], [], **REFERENCE_LINE))
            mark_names.append(REFERENCE_OMEGA)
        for j, note in enumerate(notes):  # a reference value outside Ω: said, not drawn
            if note:
                marks.append(Line2D([], [], ls="none"))
                mark_names.append(f"{omega_set.names[j]}{note}".replace("; ", ": "))
        fig.legend(
            [*keys, *marks], [*entries, *mark_names], loc="outside lower center",
            ncol=1, frameon=False, handlelength=0.8,
        )  # fmt: skip
        caption = (
            f"R(μ, ω) over Ω on {scenario} at each run's last checkpoint, the mean over seeds, "
            f"{SHARED_SCALE}. Each cell is a grid point, bounded halfway to its neighbours and "
            "by Ω's bounds; ticks at the grid values (round numbers for larger grids). Stars: "
            "each seed's worst grid point; plus: the reference ω. Panel titles: R_worst and "
            "R_ref; the legend gives each panel's configuration. " + definition
        )
    else:
        fig = Figure(figsize=(MAX_WIDTH, 2.9), layout="constrained")
        axs = fig.subplots(1, omega_set.dim, sharey=True)
        handles = []
        for a in names:
            land, style = maps[a], styles[a]
            cube = land.mean
            # Slices through the grid point that is the worst of most seeds (of those, the one
            # lowest on average): a point where R_worst is attained, drawn as in 2-D.
            counts = Counter(land.seed_worst())
            point = min(counts, key=lambda p: (-counts[p], cube[p]))
            for j, ax in enumerate(axs):
                index: list[Any] = list(point)
                index[j] = slice(None)
                (line,) = ax.plot(
                    land.axes[j],
                    cube[tuple(index)],
                    marker=style.marker,
                    ms=3,
                    color=style.colour,
                    ls=style.linestyle,
                    clip_on=False,
                )
                star = {**WORST_MARKER, "mec": style.colour}
                ax.plot(land.axes[j][point[j]], cube[point], **star, clip_on=False, zorder=5)
                ax.axhline(land.r_worst, color=style.colour, **R_WORST_LINE)
                ax.axhline(land.r_ref, color=style.colour, **R_REF_LINE)
            handles.append(line)
        for j, ax in enumerate(axs):
            omega_axis(ax.xaxis, maps[names[0]].axes[j], low[j], high[j])
            note = _reference_on_axis(ax, reference[j], low[j], high[j])
            _tick_room(ax)
            ax.set_xlabel(parameter_label(scenario, j) + note)
            ax.grid(alpha=0.3)
        axs[0].set_ylabel(f"R(μ, ω), mean over seeds {RETURN}")
        extra, extra_names = _marks_legend(any(inside))
        _legend_below(fig, [*handles, *extra], [legend_name(a) for a in names] + extra_names)
        caption = (
            f"R(μ, ω) over Ω on {scenario} at each run's last checkpoint, the mean over seeds, "
            "along each parameter through one grid point per configuration (star): the point "
            "that is the worst of most of its seeds. Dotted lines: R_worst; dash-dotted lines: "
            "R_ref; grey lines: the reference ω. " + definition
        )
    fig.suptitle(f"{scenario}: R(μ, ω) at the last checkpoint")
    return Drawn(stem, fig, caption)


# -- per-run traces ------------------------------------------------------------------------------
@_print_style
def candidate_figure(
    record: RunRecord, styles: dict[str, LabelStyle] | None = None
) -> Drawn | None:
    """ω̂_k, the chosen k' and p_k over training of one run (seed Fig. 7); None when its
    algorithm logs no candidates (or its training log was deleted). Each logged value is a
    point, never joined to the next: a candidate re-drawn between two log records (Alg. 4
    lines 7-10) jumps, and a line would draw the jump as a fast trajectory. A run with a single
    log record shows it as points too."""
    if record.config is None or not record.run.metrics.is_file():
        return None
    logs = [r for r in read_metrics(record.run, "train") if "candidate_omega" in r]
    if not logs:
        return None
    style = (styles or styles_of([record]))[record.label]
    short = style.short
    steps = np.array([r["step"] for r in logs])
    omega = np.array([r["candidate_omega"] for r in logs])  # (T, N, d)
    prob = np.array([r["candidate_prob"] for r in logs])  # (T, N)
    chosen = np.array([r["worst_candidate"] for r in logs])
    omega_set = get_scenario(record.scenario).uncertainty_set
    d, n = omega.shape[2], omega.shape[1]
    fig = Figure(figsize=(5.6, 1.45 * (d + 1) + 0.5), layout="constrained")
    axs = fig.subplots(d + 1, 1, sharex=True)
    tab10 = matplotlib.colormaps["tab10"]
    assert isinstance(tab10, ListedColormap)  # a qualitative map: its list of colours
    colours = cast(Sequence[Any], tab10.colors)  # typed ArrayLike: a list of RGB tuples
    handles = []
    points = {"ls": "none", "marker": "o", "ms": 1.6 if len(steps) > 1 else 3.0, "mew": 0}
    for j in range(d):
        for k in range(n):
            (line,) = axs[j].plot(steps, omega[:, k, j], color=colours[k % 10], **points)
            handles += [line] if j == 0 else []
        axs[j].plot(steps, omega[np.arange(len(steps)), chosen, j], "k.", ms=2)
        axs[j].set_ylim(omega_set.low[j], omega_set.high[j])  # the candidates stay in Ω
        axs[j].set_ylabel(parameter_label(record.scenario, j))
    for k in range(n):
        axs[d].plot(steps, prob[:, k], color=colours[k % 10], **points)
    axs[d].set_ylim(bottom=0)
    axs[d].set_ylabel("p_k")
    axs[d].set_xlabel("environment steps")
    for ax in axs:
        ax.grid(alpha=0.3)
    handles.append(Line2D([], [], color="k", marker=".", ls="none", ms=4))
    names = [f"ω̂_{k}" for k in range(n)] + ["k′ (chosen)"]
    if len(steps) == 1:  # one point per candidate: an axis around it, not a degenerate one
        axs[d].set_xlim(0, max(int(steps[0]), 1) * 1.1)
    # the configuration in the figure itself: the legend's title is its full label
    fig.legend(handles, names, loc="outside right upper", frameon=False,
               title=wrapped(style.legend, 24), title_fontsize=7)  # fmt: skip
    fig.suptitle(f"{record.scenario}, {short}, training seed {record.seed}: candidates")
    caption = (
        f"M2TD3's candidates on {record.scenario}, {short} (training seed {record.seed}, run "
        f"`{record.run_dir.name}`): each candidate ω̂_k by parameter (upper panels, limits at "
        "Ω's bounds), its frequency p_k (lowest panel), and dots at k′, the candidate with the "
        "lowest critic value that the actor is trained against at that step. One point per "
        "logged step, not joined: a candidate re-drawn between two records jumps."
    )
    return Drawn(f"candidates_{record.run_dir.name}", fig, caption)


def omega_curve_data(
    record: RunRecord, steps: list[int] | None = None
) -> tuple[list[int], list[np.ndarray], list[np.ndarray]]:
    """(checkpoint steps, the grid's values of each dimension j, per j an array (checkpoints,
    points) of R(μ, ω) at each value of dimension j: the mean over the grid points sharing it),
    over the checkpoints with a grid (of ``steps`` only, when given)."""
    found, grids = [], []
    for point in _points(record):
        path = record.run.grid(point.step)
        if (steps is None or point.step in steps) and path.with_suffix(".json").exists():
            found.append(point.step)
            grids.append(GridEvaluation.load(path))
    if not grids:
        return [], [], []
    axes, shape = _grid_shape(grids[0], record.scenario)
    cubes = np.array([g.point_means.reshape(shape) for g in grids])
    marginals = []
    for j in range(len(shape)):
        others = tuple(a + 1 for a in range(len(shape)) if a != j)
        marginals.append(cubes.mean(axis=others) if others else cubes)
    return found, axes, marginals


def _grid_steps(record: RunRecord) -> set[int]:
    grid = record.run.grid
    return {c.step for c in _points(record) if grid(c.step).with_suffix(".json").exists()}


@_print_style
def omega_curve_figure(
    scenario: str,
    label: str,
    group: list[RunRecord],
    styles: dict[str, LabelStyle] | None = None,
    replicated: Replicated | None = None,
) -> Drawn | None:
    """Seed Fig. 7 (upper panels) for one configuration: R(μ, ω) at each grid value of each
    parameter against training steps, the mean over seeds (± s.e.), one line per value, from
    the grids of the checkpoints its seeds share. None with fewer than two such checkpoints.
    The colour bar under each panel has a cell and a tick per grid value; seeds that are not
    independent runs get no band."""
    style = (styles or styles_of(group))[label]
    replicated = _replicated({label: group}, replicated)
    independent = (scenario, label) not in replicated
    steps = sorted(set.intersection(*(_grid_steps(r) for r in group)))
    if len(steps) < 2:
        return None
    data = [omega_curve_data(r, steps) for r in group]
    axes_values = data[0][1]
    names = get_scenario(scenario).uncertainty_set.names
    omega_set = get_scenario(scenario).uncertainty_set
    fig = Figure(figsize=(min(MAX_WIDTH, 3.3 * len(names) + 0.4), 3.2), layout="constrained")
    axs = fig.subplots(1, len(names), squeeze=False, sharey=True)[0]
    cmap = matplotlib.colormaps["viridis"]
    for j, ax in enumerate(axs):
        values = axes_values[j]
        per_seed = np.array([marginals[j] for _, _, marginals in data])  # (seeds, steps, values)
        edges = cell_edges(values, omega_set.low[j], omega_set.high[j])
        norm = BoundaryNorm(edges, cmap.N)
        for i, value in enumerate(values):
            curve = per_seed[:, :, i]
            mean = curve.mean(axis=0)
            colour = cmap(norm(value))
            ax.plot(steps, mean, color=colour, lw=1, marker="o", ms=2)
            if len(group) > 1 and independent:
                se = curve.std(axis=0, ddof=1) / np.sqrt(len(group))
                ax.fill_between(steps, mean - se, mean + se, color=colour, alpha=0.15, lw=0)
        # The colour scale under its panel, labelled with its parameter: beside the panel it
        # would read as the next panel's y label.
        mappable = ScalarMappable(norm=norm, cmap=cmap)
        bar = fig.colorbar(mappable, ax=ax, location="bottom", aspect=30, pad=0.01)
        bar.set_label(parameter_label(scenario, j))
        ticks, labels = grid_value_ticks(values)
        bar.set_ticks(ticks, labels=labels)
        ax.set_xlabel("environment steps")
        ax.grid(alpha=0.3)
        ax.ticklabel_format(axis="x", style="sci", scilimits=(-3, 4))
    axs[0].set_ylabel(f"R(μ, ω), mean over seeds {RETURN}")
    fig.suptitle(f"{scenario}, {style.short}: R(μ, ω) by parameter value (n={len(group)})")
    # the configuration in the figure itself, not only in captions.md
    key = f"{style.short}: {style.legend} {_count(group, scenario, label, replicated)}"
    fig.legend([Line2D([], [], ls="none")], [key], loc="outside lower center", frameon=False,
               handlelength=0)  # fmt: skip
    caption = (
        f"R(μ, ω) by parameter value over training on {scenario}, {style.short} (n = "
        f"{len(group)} seed{'s' * (len(group) > 1)}): for each value of a parameter (colour, "
        "its scale under the panel), the mean of R(μ, ω) over the grid points sharing that "
        "value, then the mean over seeds"
        + (", band ± standard error" if len(group) > 1 else "")
        + "; at the checkpoints evaluated on the grid for every seed."
    )
    return Drawn(f"omega_curves_{scenario}__{file_slug(style.short)}", fig, caption)


# -- the whole set -------------------------------------------------------------------------------
def draw_figures(
    records: list[RunRecord],
    styles: dict[str, LabelStyle] | None = None,
    replicated: Replicated | None = None,
) -> list[Drawn | Skip]:
    """Every figure of a report, drawn in memory (nothing written): the learning curves and
    R(μ, ω) over Ω per scenario, the candidates per run, R(μ, ω) per ω value per
    configuration; a :class:`Skip` for each figure with nothing to show. A failure here
    leaves no file half-written: :func:`save_figures` writes only what this returned."""
    styles = styles or styles_of(records)
    replicated = replicated_of(records) if replicated is None else replicated
    items: list[Drawn | Skip] = []
    groups = _by_scenario(records)
    for scenario, configurations in groups.items():
        items.append(learning_curve_figure(scenario, configurations, styles, replicated))
    for scenario, configurations in groups.items():
        items.append(omega_landscape_figure(scenario, configurations, styles, replicated))
    for record in records:
        drawn = candidate_figure(record, styles)
        items += [drawn] if drawn is not None else []
    for scenario, configurations in groups.items():
        flat = []
        for label in _ordered(configurations, styles):
            if _is_level(configurations[label]):
                continue  # one evaluation at no training step: nothing over training to draw
            curve = omega_curve_figure(scenario, label, configurations[label], styles, replicated)
            if curve is None:
                flat.append(label)
            else:
                items.append(curve)
        if flat:
            items.append(
                Skip(
                    f"omega_curves ({scenario}): not drawn for "
                    f"{', '.join(styles[a].short for a in flat)}: fewer than 2 checkpoints "
                    "evaluated on the grid for every seed (`m2td3 evaluate RUN --checkpoints "
                    "all` evaluates each)",
                    tuple(f"omega_curves_{scenario}__{file_slug(styles[a].short)}" for a in flat),
                )
            )
    return items


def save_figures(
    items: list[Drawn | Skip], out_dir: Path, formats: tuple[str, ...] = ("png",)
) -> FigureSet:
    """The figures :func:`draw_figures` drew, saved in each of ``formats`` (each file atomic);
    a skipped figure is a note of one line, and an earlier report's file of it is removed."""
    report = ReportFolder(out_dir)
    result = FigureSet()
    stems: list[str] = []
    for item in items:
        if isinstance(item, Drawn):
            paths = save_figure(item.figure, report.root / item.stem, formats)
            result.paths += paths
            result.captions.append((paths, item.caption))
            stems.append(item.stem)
        else:
            result.notes.append(item.note)
            for stem in item.stems:
                _remove(report, stem, FORMATS)
    for stem in stems:  # formats not asked for this time are an earlier report's: not these
        _remove(report, stem, [f for f in FORMATS if f not in formats])
    return result


def report_figures(
    records: list[RunRecord],
    out_dir: Path,
    formats: tuple[str, ...] = ("png",),
    styles: dict[str, LabelStyle] | None = None,
    replicated: Replicated | None = None,
) -> FigureSet:
    """Every figure of a report (:func:`draw_figures`), saved in each of ``formats``
    (:func:`save_figures`)."""
    return save_figures(draw_figures(records, styles, replicated), out_dir, formats)


def _remove(report: ReportFolder, stem: str, formats: Any) -> None:
    for fmt in formats:
        (report.root / f"{stem}.{fmt}").unlink(missing_ok=True)
