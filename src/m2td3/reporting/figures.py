"""Figures (PNG): learning curves (seed Fig. 2-3), R(μ, ω) over Ω (Fig. 4-6), ω̂_k (Fig. 7).

Sized for print: a figure is at most 7.2 in wide (a two-column paper's text width) with 7-8 pt
text, so it is legible at 100 % in a paper. Curves carry markers (a configuration with one
checkpoint is a point, and the figure says so); legends use short labels, with a key under the
figure that maps each to its full configuration (the row label of table.md).
"""

from __future__ import annotations

import functools
import math
import textwrap
from collections import defaultdict
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
from matplotlib.figure import Figure

from m2td3.reporting.tables import RunRecord
from m2td3.run_folder import ReportFolder, read_metrics
from m2td3.run_folder.grid import GridEvaluation
from m2td3.scenarios import get_scenario

#: Text sizes for a figure printed at its own size.
PRINT_STYLE = {
    "font.size": 8,
    "axes.titlesize": 8,
    "axes.labelsize": 8,
    "legend.fontsize": 7,
    "xtick.labelsize": 7,
    "ytick.labelsize": 7,
    "figure.titlesize": 9,
}
#: The widest figure (inches): a two-column paper's text width.
MAX_WIDTH = 7.2
RETURN = "(return)"
ONE_CHECKPOINT = "one checkpoint: a point, not a curve"
SHARED_SCALE = "one colour scale for all panels"
#: The worst grid point: a white star edged in black, visible on any colour of the map.
#: Policies evaluated from elsewhere: dark grey horizontal lines, one line style each.
EXTERNAL_STYLES = ("--", ":", "-.", (0, (5, 1, 1, 1, 1, 1)))
WORST_MARKER = {"marker": "*", "ms": 11, "mfc": "white", "mec": "black", "mew": 1.2, "ls": "none"}


def _print_style(function):
    @functools.wraps(function)
    def styled(*args, **kwargs):
        with plt.rc_context(PRINT_STYLE):
            return function(*args, **kwargs)

    return styled


def _by_scenario(records: list[RunRecord]) -> dict[str, dict[str, list[RunRecord]]]:
    groups: dict[str, dict[str, list[RunRecord]]] = defaultdict(lambda: defaultdict(list))
    for record in records:
        groups[record.scenario][record.label].append(record)
    return groups


# -- short labels and their key ------------------------------------------------------------------
def _base_label(label: str) -> str:
    """The algorithm (or external policy) name that starts a configuration label."""
    return label.split(" [", 1)[0].split(" (", 1)[0].split(", ", 1)[0].strip() or label


def short_labels(labels: list[str]) -> dict[str, str]:
    """A short legend label for each full configuration label: its algorithm's name, numbered
    (``m2td3 #1``, ``m2td3 #2``) when several configurations share it."""
    ordered = sorted(set(labels))
    by_base: dict[str, list[str]] = defaultdict(list)
    for label in ordered:
        by_base[_base_label(label)].append(label)
    short = {}
    for base, members in by_base.items():
        for i, label in enumerate(members, 1):
            short[label] = base if len(members) == 1 else f"{base} #{i}"
    return short


def colours(short: dict[str, str]) -> dict[str, str]:
    """One colour per configuration, the same in every figure of a scenario."""
    order = sorted(short, key=short.get)
    return {label: f"C{i % 10}" for i, label in enumerate(order)}


def label_key(short: dict[str, str]) -> list[str]:
    """``short = full configuration`` for every label that was shortened."""
    return [f"{s} = {full}" for full, s in sorted(short.items(), key=lambda i: i[1]) if s != full]


def layout_with_notes(fig: Figure, notes: list[str]) -> None:
    """Lay the axes out, with the notes (the label key, remarks) as lines under them; the
    figure grows by the height they need."""
    width, height = fig.get_size_inches()
    lines = [wrapped for note in notes for wrapped in textwrap.wrap(note, int(width * 15))]
    extra = 0.13 * len(lines) + (0.1 if lines else 0.0)
    fig.set_size_inches(width, height + extra)
    bottom = extra / (height + extra)
    engine = fig.get_layout_engine()
    if engine is not None:  # constrained (a colour bar beside the axes)
        engine.set(rect=(0, bottom, 1, 1 - bottom))
    else:
        fig.tight_layout(rect=(0, bottom, 1, 1))
    if lines:
        fig.text(
            0.01, 0.04 / (height + extra), "\n".join(lines), fontsize=6.5, va="bottom", ha="left"
        )


# -- learning curves -----------------------------------------------------------------------------
def _band(ax, x, values: np.ndarray, label: str, **style) -> None:
    """Mean ± s.e. over seeds (rows of ``values``), markers at the checkpoints; one checkpoint is
    a marker with an error bar (a band of one point would be invisible)."""
    mean = values.mean(axis=0)
    se = values.std(axis=0, ddof=1) / np.sqrt(len(values)) if len(values) > 1 else 0 * mean
    (line,) = ax.plot(x, mean, marker="o", ms=3.5, label=label, **style)
    if len(x) == 1:
        ax.errorbar(x, mean, yerr=se, color=line.get_color(), capsize=3, ls="none")
    else:
        ax.fill_between(x, mean - se, mean + se, color=line.get_color(), alpha=0.25, lw=0)


def _common_steps(group: list[RunRecord]) -> list[int]:
    return sorted(set.intersection(*({c.step for c in r.summary.checkpoints} for r in group)))


def _metric_values(group: list[RunRecord], steps: list[int], metric: str) -> np.ndarray:
    return np.array([[getattr(r.summary.point(s), metric) for s in steps] for r in group])


@_print_style
def learning_curve_figure(scenario: str, configurations: dict[str, list[RunRecord]]) -> Figure:
    """R_worst and R_average against training steps, mean ± s.e. over seeds, one line per
    configuration. A policy evaluated from elsewhere (``evaluate --policy``) has no training
    steps: it is a dashed horizontal line at its value, not a point at step 0."""
    fig, axes = plt.subplots(1, 2, figsize=(MAX_WIDTH, 2.8))
    short = short_labels(list(configurations))
    colour = colours(short)
    single, externals_drawn = [], 0
    for label, group in sorted(configurations.items(), key=lambda item: short[item[0]]):
        trained = [r for r in group if r.config is not None]
        external = [r for r in group if r.config is None]
        steps = _common_steps(trained) if trained else []
        for ax, metric in zip(axes, ("worst", "average")):
            if steps:
                one = ", 1 checkpoint" if len(steps) == 1 else ""
                legend = f"{short[label]} (n={len(trained)}{one})"
                values = _metric_values(trained, steps, metric)
                _band(ax, steps, values, legend, color=colour[label])
            if external:
                value = float(np.mean([getattr(r.summary.last, metric) for r in external]))
                style = EXTERNAL_STYLES[externals_drawn % len(EXTERNAL_STYLES)]
                ax.axhline(
                    value,
                    ls=style,
                    lw=1.2,
                    color="0.25",
                    label=f"{short[label]} (n={len(external)}, external)",
                )
        externals_drawn += bool(external)
        if len(steps) == 1:
            single.append(short[label])
    for ax, metric in zip(axes, ("R_worst", "R_average")):
        ax.set_xlabel("environment steps")
        ax.set_ylabel(f"{metric} {RETURN}")
        ax.set_title(f"{scenario}: {'worst-case' if metric == 'R_worst' else 'average'} return")
        ax.grid(alpha=0.3)
        ax.ticklabel_format(axis="x", style="sci", scilimits=(-3, 4))
    axes[0].legend(fontsize=6.5)
    notes = ["Lines: mean over training seeds (n); bands: ± standard error."]
    if single:
        notes.append(f"{', '.join(single)}: {ONE_CHECKPOINT} (mean ± s.e. over seeds).")
    if any(r.config is None for g in configurations.values() for r in g):
        notes.append("external: a policy evaluated with `evaluate --policy` (not trained here).")
    layout_with_notes(fig, [*notes, *label_key(short)])
    return fig


def learning_curves(records: list[RunRecord], out_dir: Path) -> list[Path]:
    """R_worst and R_average against training steps, mean ± s.e. over seeds."""
    paths = []
    for scenario, configurations in _by_scenario(records).items():
        fig = learning_curve_figure(scenario, configurations)
        paths.append(_save(fig, ReportFolder(out_dir).figure("learning_curves", scenario)))
    return paths


# -- the return over Ω ---------------------------------------------------------------------------
def _last_grids(group: list[RunRecord]) -> list[GridEvaluation]:
    """The last checkpoint's grid of each run that still has it (cached grids may be deleted)."""
    grids = []
    for record in group:
        path = record.run.grid(record.summary.last.step)
        if path.with_suffix(".json").exists():
            grids.append(GridEvaluation.load(path))
    return grids


@_print_style
def omega_landscape_figure(
    scenario: str, configurations: dict[str, list[RunRecord]]
) -> Figure | None:
    """R(μ, ω) over Ω per configuration (mean over seeds), the worst grid point marked: curves
    for 1-D Ω, heat maps on one shared colour scale for 2-D, slices through the worst point
    for 3-D. None when no run has its last grid."""
    omega_set = get_scenario(scenario).uncertainty_set
    grids = {a: _last_grids(group) for a, group in configurations.items()}
    short = short_labels(list(configurations))  # the learning curves' labels and colours
    colour = colours(short)
    names = sorted((a for a in grids if grids[a]), key=short.get)
    if not names:
        return None
    means = {a: np.array([g.point_means for g in grids[a]]) for a in names}
    n = len(grids[names[0]][0].omegas)
    points = round(n ** (1 / omega_set.dim))
    axes_values = omega_set.grid_axes(points)
    caption = f"{scenario}: R(μ, ω) at the last checkpoint, mean over seeds"
    if omega_set.dim == 1:
        fig, ax = plt.subplots(figsize=(4.8, 3.0))
        for a in names:
            _band(ax, axes_values[0], means[a], short[a], color=colour[a])
            avg = means[a].mean(axis=0)
            ax.axhline(avg.min(), ls="--", lw=0.8, color=colour[a])
            ax.plot(axes_values[0][avg.argmin()], avg.min(), **WORST_MARKER)
        ax.plot([], [], **WORST_MARKER, label="worst ω")
        ax.set_xlabel(omega_set.names[0])
        ax.set_ylabel(f"R(μ, ω) {RETURN}")
        ax.legend(fontsize=6.5)
        ax.grid(alpha=0.3)
    elif omega_set.dim == 2:
        surfaces = {a: means[a].mean(axis=0).reshape(points, points) for a in names}
        low = min(float(s.min()) for s in surfaces.values())
        high = max(float(s.max()) for s in surfaces.values())
        cols = min(len(names), 3)
        rows = math.ceil(len(names) / cols)
        fig, axs = plt.subplots(
            rows,
            cols,
            figsize=(min(MAX_WIDTH, 2.3 * cols + 0.8), 2.1 * rows + 0.3),
            squeeze=False,
            layout="constrained",
        )
        # pixels centred on the grid points (the worst point's marker sits on its pixel)
        half = [(v[1] - v[0]) / 2 for v in axes_values]
        extent = (
            axes_values[0][0] - half[0],
            axes_values[0][-1] + half[0],
            axes_values[1][0] - half[1],
            axes_values[1][-1] + half[1],
        )
        image = None
        for ax, a in zip(axs.flat, names):
            surface = surfaces[a]
            image = ax.imshow(
                surface.T,
                origin="lower",
                aspect="auto",
                vmin=low,
                vmax=high,
                extent=extent,
            )
            i, j = np.unravel_index(surface.argmin(), surface.shape)
            ax.plot(axes_values[0][i], axes_values[1][j], **WORST_MARKER)
            ax.set_title(f"{short[a]}: worst {surface.min():.1f}")
            ax.set_xlabel(omega_set.names[0])
            ax.set_ylabel(omega_set.names[1])
        for ax in list(axs.flat)[len(names) :]:
            ax.set_visible(False)
        bar = fig.colorbar(image, ax=axs, shrink=0.9, aspect=25)
        bar.set_label(f"R(μ, ω) {RETURN}")
        caption += f"; {SHARED_SCALE}; ☆ worst ω"
    else:
        fig, axs = plt.subplots(1, omega_set.dim, figsize=(MAX_WIDTH, 2.6))
        for a in names:
            cube = means[a].mean(axis=0).reshape((points,) * omega_set.dim)
            worst = np.unravel_index(cube.argmin(), cube.shape)
            for j, ax in enumerate(axs):
                index = list(worst)
                index[j] = slice(None)
                (line,) = ax.plot(
                    axes_values[j],
                    cube[tuple(index)],
                    marker="o",
                    ms=3,
                    color=colour[a],
                    label=short[a],
                )
                edged = {**WORST_MARKER, "mec": line.get_color()}
                ax.plot(axes_values[j][worst[j]], cube[worst], **edged)
                ax.set_xlabel(omega_set.names[j])
                ax.grid(alpha=0.3)
        axs[0].set_ylabel(f"R(μ, ω) {RETURN}")
        axs[0].legend(fontsize=6.5)
        caption += "; slices through ☆, the worst ω"
    width = fig.get_size_inches()[0]
    fig.suptitle("\n".join(textwrap.wrap(caption, int(width * 13))))
    layout_with_notes(fig, label_key({a: short[a] for a in names}))
    return fig


def omega_landscapes(records: list[RunRecord], out_dir: Path) -> list[Path]:
    """R(μ, ω) over Ω per configuration, one figure per scenario (see
    :func:`omega_landscape_figure`)."""
    paths = []
    for scenario, configurations in _by_scenario(records).items():
        fig = omega_landscape_figure(scenario, configurations)
        if fig is not None:
            paths.append(_save(fig, ReportFolder(out_dir).figure("omega_landscape", scenario)))
    return paths


# -- per-run traces ------------------------------------------------------------------------------
@_print_style
def candidate_traces(records: list[RunRecord], out_dir: Path) -> list[Path]:
    """ω̂_k and p_k over training for every run that has candidates (seed Fig. 7)."""
    paths = []
    for record in records:
        if not record.run.metrics.is_file():
            continue  # the training log was deleted: no trace to draw
        logs = [r for r in read_metrics(record.run, "train") if "candidate_omega" in r]
        if not logs:
            continue
        steps = np.array([r["step"] for r in logs])
        omega = np.array([r["candidate_omega"] for r in logs])  # (T, N, d)
        prob = np.array([r["candidate_prob"] for r in logs])  # (T, N)
        worst = np.array([r["worst_candidate"] for r in logs])
        names = get_scenario(record.scenario).uncertainty_set.names
        d = omega.shape[2]
        fig, axs = plt.subplots(d + 1, 1, figsize=(5, 1.6 * (d + 1)), sharex=True)
        for j in range(d):
            for k in range(omega.shape[1]):
                axs[j].plot(steps, omega[:, k, j], lw=0.8, label=f"ω̂_{k}")
            axs[j].plot(steps, omega[np.arange(len(steps)), worst, j], "k.", ms=2, label="worst k'")
            axs[j].set_ylabel(names[j])
        axs[0].legend(fontsize=6, ncol=3)
        for k in range(prob.shape[1]):
            axs[d].plot(steps, prob[:, k], lw=0.8)
        axs[d].set_ylabel("p_k")
        axs[d].set_xlabel("environment steps")
        fig.suptitle(f"{record.scenario}, {record.algorithm}, seed {record.seed}: candidates")
        fig.tight_layout()
        paths.append(_save(fig, ReportFolder(out_dir).figure("candidates", record.run_dir.name)))
    return paths


def omega_curve_data(record: RunRecord) -> tuple[list[int], list[np.ndarray], list[np.ndarray]]:
    """(checkpoint steps, the grid's values of each dimension j, per j an array (checkpoints,
    points) of R(μ, ω) at each value of dimension j: the mean over the grid points sharing it)."""
    steps, grids = [], []
    for point in record.summary.checkpoints:
        path = record.run.grid(point.step)
        if path.with_suffix(".json").exists():
            steps.append(point.step)
            grids.append(GridEvaluation.load(path))
    if not grids:
        return [], [], []
    omega_set = get_scenario(record.scenario).uncertainty_set
    points = round(len(grids[0].omegas) ** (1 / omega_set.dim))
    cubes = np.array([g.point_means.reshape((points,) * omega_set.dim) for g in grids])
    marginals = []
    for j in range(omega_set.dim):
        others = tuple(a + 1 for a in range(omega_set.dim) if a != j)
        marginals.append(cubes.mean(axis=others) if others else cubes)
    return steps, omega_set.grid_axes(points), marginals


@_print_style
def omega_curves(records: list[RunRecord], out_dir: Path) -> list[Path]:
    """Seed Fig. 7 (upper panels): R(μ, ω) at the equally spaced ω of each dimension against
    training steps, one line per ω, from the grid evaluation of every checkpoint."""
    paths = []
    for record in records:
        steps, axes_values, marginals = omega_curve_data(record)
        if len(steps) < 2:
            continue  # one checkpoint is no curve
        names = get_scenario(record.scenario).uncertainty_set.names
        width = min(MAX_WIDTH, 3.6 * len(names))
        fig, axs = plt.subplots(1, len(names), figsize=(width, 2.8), squeeze=False)
        for j, ax in enumerate(axs[0]):
            colors = plt.cm.viridis(np.linspace(0, 1, len(axes_values[j])))
            for i, value in enumerate(axes_values[j]):
                ax.plot(
                    steps,
                    marginals[j][:, i],
                    color=colors[i],
                    lw=1,
                    marker="o",
                    ms=2,
                    label=f"{value:.3g}",
                )
            ax.set_xlabel("environment steps")
            ax.set_ylabel(f"R(μ, ω) by {names[j]} {RETURN}")
            ax.legend(fontsize=5.5, ncol=2, title=names[j], title_fontsize=6)
        fig.suptitle(f"{record.scenario}, training seed {record.seed}: {_base_label(record.label)}")
        base = _base_label(record.label)
        layout_with_notes(fig, [f"{base} = {record.label}"] if base != record.label else [])
        paths.append(_save(fig, ReportFolder(out_dir).figure("omega_curves", record.run_dir.name)))
    return paths


def _save(fig, path: Path) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.stem}.tmp.png")
    fig.savefig(tmp, dpi=150)
    plt.close(fig)
    tmp.replace(path)
    return path
