"""Figures (PNG): learning curves (seed Fig. 2-3), R(μ, ω) over Ω (Fig. 4-6), ω̂_k (Fig. 7)."""

from __future__ import annotations

from collections import defaultdict
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

from m2td3.evaluation.grid import GridEvaluation
from m2td3.reporting.tables import RunRecord
from m2td3.run_folder import ReportFolder, read_metrics
from m2td3.scenarios import get_scenario


def _by_scenario(records: list[RunRecord]) -> dict[str, dict[str, list[RunRecord]]]:
    groups: dict[str, dict[str, list[RunRecord]]] = defaultdict(lambda: defaultdict(list))
    for record in records:
        groups[record.scenario][record.label].append(record)
    return groups


def _band(ax, x, values: np.ndarray, label: str) -> None:
    mean = values.mean(axis=0)
    se = values.std(axis=0, ddof=1) / np.sqrt(len(values)) if len(values) > 1 else 0 * mean
    (line,) = ax.plot(x, mean, label=label)
    ax.fill_between(x, mean - se, mean + se, color=line.get_color(), alpha=0.25)


def learning_curves(records: list[RunRecord], out_dir: Path) -> list[Path]:
    """R_worst and R_average against training steps, mean ± s.e. over seeds."""
    paths = []
    for scenario, algorithms in _by_scenario(records).items():
        fig, axes = plt.subplots(1, 2, figsize=(10, 3.8))
        for algorithm, group in sorted(algorithms.items()):
            common = sorted(
                set.intersection(*({c["step"] for c in r.summary["checkpoints"]} for r in group))
            )
            if not common:
                continue
            for ax, metric in zip(axes, ("worst", "average")):
                values = np.array(
                    [
                        [
                            {c["step"]: c[metric] for c in r.summary["checkpoints"]}[s]
                            for s in common
                        ]
                        for r in group
                    ]
                )
                _band(ax, common, values, f"{algorithm} (n={len(group)})")
        for ax, title in zip(axes, ("worst-case return R_worst", "average return R_average")):
            ax.set_xlabel("environment steps")
            ax.set_title(f"{scenario}: {title}")
            ax.grid(alpha=0.3)
        axes[0].legend(fontsize=8)
        fig.tight_layout()
        paths.append(_save(fig, ReportFolder(out_dir).figure("learning_curves", scenario)))
    return paths


def _last_grids(group: list[RunRecord]) -> list[GridEvaluation]:
    """The last checkpoint's grid of each run that still has it (cached grids may be deleted)."""
    grids = []
    for record in group:
        path = record.run.grid(record.summary["last"]["step"])
        if path.with_suffix(".json").exists():
            grids.append(GridEvaluation.load(path))
    return grids


def omega_landscapes(records: list[RunRecord], out_dir: Path) -> list[Path]:
    """R(μ, ω) over Ω per algorithm (mean over seeds), the worst grid point marked:
    curves for 1-D Ω, heat maps for 2-D, slices through the worst point for 3-D."""
    paths = []
    for scenario, algorithms in _by_scenario(records).items():
        omega_set = get_scenario(scenario).uncertainty_set
        grids = {a: _last_grids(group) for a, group in algorithms.items()}
        names = sorted(a for a in grids if grids[a])
        if not names:
            continue
        means = {a: np.array([g.point_means for g in grids[a]]) for a in names}
        n = len(grids[names[0]][0].omegas)
        points = round(n ** (1 / omega_set.dim))
        axes_values = omega_set.grid_axes(points)
        if omega_set.dim == 1:
            fig, ax = plt.subplots(figsize=(5.5, 3.8))
            for a in names:
                _band(ax, axes_values[0], means[a], a)
                avg = means[a].mean(axis=0)
                ax.axhline(avg.min(), ls="--", lw=0.8, color=ax.lines[-1].get_color())
                ax.plot(axes_values[0][avg.argmin()], avg.min(), "kx")
            ax.set_xlabel(omega_set.names[0])
            ax.set_ylabel("R(μ, ω)")
            ax.legend(fontsize=8)
            ax.grid(alpha=0.3)
        elif omega_set.dim == 2:
            fig, axs = plt.subplots(1, len(names), figsize=(4.2 * len(names), 3.6), squeeze=False)
            for ax, a in zip(axs[0], names):
                surface = means[a].mean(axis=0).reshape(points, points)
                image = ax.imshow(
                    surface.T,
                    origin="lower",
                    aspect="auto",
                    extent=(
                        omega_set.low[0],
                        omega_set.high[0],
                        omega_set.low[1],
                        omega_set.high[1],
                    ),
                )
                i, j = np.unravel_index(surface.argmin(), surface.shape)
                ax.plot(axes_values[0][i], axes_values[1][j], "rx", ms=10)
                ax.set_title(f"{a}: worst {surface.min():.1f}")
                ax.set_xlabel(omega_set.names[0])
                ax.set_ylabel(omega_set.names[1])
                fig.colorbar(image, ax=ax)
        else:
            fig, axs = plt.subplots(1, omega_set.dim, figsize=(4.2 * omega_set.dim, 3.6))
            for a in names:
                cube = means[a].mean(axis=0).reshape((points,) * omega_set.dim)
                worst = np.unravel_index(cube.argmin(), cube.shape)
                for j, ax in enumerate(axs):
                    index = list(worst)
                    index[j] = slice(None)
                    (line,) = ax.plot(axes_values[j], cube[tuple(index)], label=a)
                    ax.plot(axes_values[j][worst[j]], cube[worst], "x", color=line.get_color())
                    ax.set_xlabel(f"{omega_set.names[j]} (others at the worst point)")
            axs[0].set_ylabel("R(μ, ω)")
            axs[0].legend(fontsize=8)
        fig.suptitle(f"{scenario}: return over Ω (last checkpoint)")
        fig.tight_layout()
        paths.append(_save(fig, ReportFolder(out_dir).figure("omega_landscape", scenario)))
    return paths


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
        fig, axs = plt.subplots(d + 1, 1, figsize=(7, 2.4 * (d + 1)), sharex=True)
        for j in range(d):
            for k in range(omega.shape[1]):
                axs[j].plot(steps, omega[:, k, j], lw=0.8, label=f"ω̂_{k}")
            axs[j].plot(steps, omega[np.arange(len(steps)), worst, j], "k.", ms=2, label="worst k'")
            axs[j].set_ylabel(names[j])
        axs[0].legend(fontsize=7, ncol=3)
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
    for point in record.summary.get("checkpoints", []):
        path = record.run.grid(point["step"])
        if path.with_suffix(".json").exists():
            steps.append(point["step"])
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


def omega_curves(records: list[RunRecord], out_dir: Path) -> list[Path]:
    """Seed Fig. 7 (upper panels): R(μ, ω) at the equally spaced ω of each dimension against
    training steps, one line per ω, from the grid evaluation of every checkpoint."""
    paths = []
    for record in records:
        steps, axes_values, marginals = omega_curve_data(record)
        if len(steps) < 2:
            continue  # one checkpoint is no curve
        names = get_scenario(record.scenario).uncertainty_set.names
        fig, axs = plt.subplots(1, len(names), figsize=(5 * len(names), 3.6), squeeze=False)
        for j, ax in enumerate(axs[0]):
            colors = plt.cm.viridis(np.linspace(0, 1, len(axes_values[j])))
            for i, value in enumerate(axes_values[j]):
                ax.plot(steps, marginals[j][:, i], color=colors[i], lw=1, label=f"{value:.3g}")
            ax.set_xlabel("environment steps")
            ax.set_ylabel(f"R(μ, ω) by {names[j]}")
            ax.legend(fontsize=6, ncol=2, title=names[j], title_fontsize=7)
        fig.suptitle(f"{record.scenario}, seed {record.seed}: {record.label}", fontsize=8)
        fig.tight_layout()
        paths.append(_save(fig, ReportFolder(out_dir).figure("omega_curves", record.run_dir.name)))
    return paths


def _save(fig, path: Path) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.stem}.tmp.png")
    fig.savefig(tmp, dpi=110)
    plt.close(fig)
    tmp.replace(path)
    return path
