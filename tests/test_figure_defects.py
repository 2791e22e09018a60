"""The figure defects a referee found (issue 41, item 7), each checked on the matplotlib artists:
units on the parameter axes, R_ref and the reference ω marked, markers at Ω's bounds drawn
whole, candidates not joined across re-draws, one log point visible, colour-bar ticks at the
grid values, zero-width intervals in their colour, pseudo-replicated seeds not drawn as
independent runs, colours that do not depend on the rest of the report, legends that carry
the key."""

from __future__ import annotations

import json

import numpy as np
from matplotlib.collections import PolyCollection
from matplotlib.colors import to_rgb

from m2td3.reporting.figures import (
    NOT_INDEPENDENT,
    REFERENCE_MARKER,
    WORST_MARKER,
    candidate_figure,
    learning_curve_figure,
    omega_curve_figure,
    omega_landscape_figure,
)
from m2td3.reporting.style import label_styles
from m2td3.reporting.tables import RunRecord, configuration_label
from m2td3.run_folder import RunFolder, TrainConfig, write_bytes
from m2td3.run_folder.grid import GridEvaluation
from m2td3.run_folder.summary import CurvePoint, EvaluationSummary
from m2td3.scenarios import get_scenario


def _record(tmp_path, scenario, seed=0, steps=(1000, 2000), points=3, digest="", flat=False,
            level=10.0):  # fmt: skip
    """A trained run's record with a grid at each step: R(μ, ω) lowest at Ω's low corner (or
    the same everywhere with ``flat``), R_ref = level + 5."""
    omega_set = get_scenario(scenario).uncertainty_set
    run = RunFolder(tmp_path / f"{scenario}_{seed}_{digest[:1]}")
    omegas = omega_set.grid(points)
    spread = (omegas - omega_set.low).sum(axis=1)
    curve = []
    for step in steps:
        value = np.full(len(omegas), level) if flat else level + step / 1000 + spread
        returns = value[:, None]
        grid = GridEvaluation(scenario, omegas, returns, np.ones_like(returns),
                              np.array([level + 5]), np.ones(1), points, 0)  # fmt: skip
        grid.save(run.grid(step))
        curve.append(CurvePoint(step, grid.statistics(), tuple(grid.worst_omega), scenario,
                                digest or "0" * 64, points, 1, 0))  # fmt: skip
    summary = EvaluationSummary(scenario, "m2td3", seed, "paper", tuple(curve), curve[-1])
    config = TrainConfig.create(scenario, "m2td3", seed=seed, steps=max(steps))
    label = configuration_label(config, curve[-1])
    return RunRecord(run, scenario, "m2td3", seed, summary, label, config)


def _legend_texts(fig) -> list[str]:
    return [t.get_text().replace("\n", " ") for lg in fig.legends for t in lg.get_texts()]


# -- units -------------------------------------------------------------------------------------
def test_parameter_axes_carry_their_units(tmp_path):
    one = _record(tmp_path, "InvertedPendulum-1")
    [ax] = omega_landscape_figure("InvertedPendulum-1", {one.label: [one]}).figure.axes
    assert ax.get_xlabel() == "pole mass (kg)"
    two = _record(tmp_path, "Hopper-2")
    fig = omega_landscape_figure("Hopper-2", {two.label: [two]}).figure
    panel = next(ax for ax in fig.axes if ax.collections and ax.get_title())
    assert panel.get_xlabel() == "world friction (dimensionless)"
    assert panel.get_ylabel() == "torso mass (kg)"
    curves = omega_curve_figure("Hopper-2", two.label, [two]).figure
    bars = [ax.get_xlabel() for ax in curves.axes if ax.get_xlabel().endswith(")")]
    assert "world friction (dimensionless)" in bars and "torso mass (kg)" in bars


# -- R_ref and the reference ω -----------------------------------------------------------------
def test_r_ref_and_the_reference_omega_are_marked(tmp_path):
    scenario = "InvertedPendulum-1"
    reference = get_scenario(scenario).uncertainty_set.reference[0]  # inside Ω
    one = _record(tmp_path, scenario)
    fig = omega_landscape_figure(scenario, {one.label: [one]}).figure
    [ax] = fig.axes
    r_ref = [ln for ln in ax.lines if ln.get_linestyle() == "-."]
    assert [float(ln.get_ydata()[0]) for ln in r_ref] == [one.summary.last.reference]
    verticals = [ln for ln in ax.lines if list(ln.get_ydata()) == [0, 1]]
    assert [float(ln.get_xdata()[0]) for ln in verticals] == [reference]
    assert {"R_ref", "reference ω"} <= set(_legend_texts(fig))
    # 2-D with the reference inside Ω (HalfCheetah-2): a plus at it, R_ref in the title
    cheetah = _record(tmp_path, "HalfCheetah-2")
    fig = omega_landscape_figure("HalfCheetah-2", {cheetah.label: [cheetah]}).figure
    panel = next(ax for ax in fig.axes if ax.collections and ax.get_title())
    [plus] = [ln for ln in panel.lines if ln.get_marker() == REFERENCE_MARKER["marker"]]
    omega_ref = get_scenario("HalfCheetah-2").uncertainty_set.reference
    assert (plus.get_xdata()[0], plus.get_ydata()[0]) == tuple(omega_ref)
    assert f"R_ref {cheetah.summary.last.reference:.1f}" in panel.get_title()
    # Hopper-2's reference torso mass lies above Ω: said in the legend, not drawn off the map
    hopper = _record(tmp_path, "Hopper-2")
    fig = omega_landscape_figure("Hopper-2", {hopper.label: [hopper]}).figure
    assert "torso mass: ref. 3.67 above Ω" in _legend_texts(fig)


# -- markers at Ω's bounds ---------------------------------------------------------------------
def test_markers_at_the_bounds_of_omega_are_drawn_whole(tmp_path):
    for scenario in ("InvertedPendulum-1", "Hopper-2", "Hopper-3"):
        omega_set = get_scenario(scenario).uncertainty_set
        record = _record(tmp_path, scenario)
        fig = omega_landscape_figure(scenario, {record.label: [record]}).figure
        bounds = {*omega_set.low.tolist(), *omega_set.high.tolist()}
        at_bounds = [
            ln
            for ax in fig.axes
            for ln in ax.lines
            if ln.get_marker() not in ("None", "", None)
            and bounds & {float(x) for x in np.atleast_1d(ln.get_xdata())}
        ]
        assert at_bounds, scenario
        assert all(not ln.get_clip_on() for ln in at_bounds), scenario
        stars = [ln for ln in at_bounds if ln.get_marker() == WORST_MARKER["marker"]]
        assert stars, scenario  # the worst point is Ω's low corner in these runs


# -- candidates --------------------------------------------------------------------------------
def _with_candidates(record: RunRecord, steps: list[int]) -> RunRecord:
    omega_set = get_scenario(record.scenario).uncertainty_set
    span = omega_set.high - omega_set.low
    rows = []
    for i, step in enumerate(steps):
        # ω̂_0 is re-drawn between the second and third records: a jump across Ω
        where = [[0.1 if i < 2 else 0.9], [0.5], [0.8]]
        rows.append({"kind": "train", "step": step,
                     "candidate_omega": (omega_set.low + span * where).tolist(),
                     "candidate_prob": [0.5, 0.3, 0.2], "worst_candidate": 0})  # fmt: skip
    write_bytes(record.run.metrics, "".join(json.dumps(r) + "\n" for r in rows).encode())
    return record


def test_candidates_are_points_never_joined_across_a_redraw(tmp_path):
    record = _with_candidates(_record(tmp_path, "Hopper-2"), [100, 200, 300, 400])
    fig = candidate_figure(record).figure
    omega_axes = fig.axes[:2]
    candidates = [ln for ax in omega_axes for ln in ax.lines if len(ln.get_xdata()) == 4]
    assert len(candidates) >= 6
    assert all(ln.get_linestyle() == "None" for ln in candidates)  # points, no segment
    assert sum(ln.get_marker() == "o" for ln in candidates) == 6  # 3 candidates × 2 parameters
    assert omega_axes[0].get_ylabel() == "world friction (dimensionless)"
    # the configuration in the figure itself: the legend's title is its full label
    assert fig.legends[0].get_title().get_text().replace("\n", " ") == record.label


def test_the_candidates_figure_with_one_log_point_shows_it(tmp_path):
    record = _with_candidates(_record(tmp_path, "Hopper-2"), [100])
    fig = candidate_figure(record).figure
    drawn = [ln for ax in fig.axes for ln in ax.lines if list(ln.get_xdata()) == [100]]
    assert len(drawn) >= 3 * 3  # three candidates on each of two ω panels and p_k
    assert all(ln.get_marker() not in ("None", "") and ln.get_markersize() > 0 for ln in drawn)
    low, high = fig.axes[-1].get_xlim()
    assert low <= 100 <= high and high - low > 50  # an axis around the point, not a sliver


# -- colour-bar ticks --------------------------------------------------------------------------
def test_colour_bar_ticks_are_the_grid_values(tmp_path):
    record = _record(tmp_path, "Hopper-2", points=10)
    fig = omega_curve_figure("Hopper-2", record.label, [record]).figure
    grids = get_scenario("Hopper-2").uncertainty_set.grid_axes(10)
    bars = [ax for ax in fig.axes if ax.get_xlabel().endswith(")") and not ax.lines]
    assert len(bars) == 2
    for bar, values in zip(bars, grids):
        np.testing.assert_allclose(bar.get_xticks(), values)  # one tick per colour cell
        labels = [t.get_text() for t in bar.get_xticklabels()]
        assert labels[0] and labels[-1]  # the ends are labelled


# -- zero-width intervals ----------------------------------------------------------------------
def test_a_zero_width_interval_keeps_its_colour():
    from m2td3.reporting import robust_stats as rs

    labels = ["m2td3", "td3"]
    scores = {"m2td3": np.array([[5.0], [5.0], [5.0]]), "td3": np.array([[1.0], [2.0], [3.0]])}
    stats = rs.robust_statistics(scores, ["Hopper-1"], reps=100)
    m2 = next(a for a in stats.aggregates if a.algorithm == "m2td3")
    assert m2.iqm.low == m2.iqm.high == 5.0  # nothing for a bar to span
    styles = label_styles(labels)
    figure = rs.interval_plot(stats, styles)
    ax = figure.axes[0]
    marks = [ln for ln in ax.lines if ln.get_marker() == "D"]
    coloured = {(float(ln.get_xdata()[0]), float(ln.get_ydata()[0])): to_rgb(ln.get_color())
                for ln in marks}  # fmt: skip
    assert coloured[(5.0, 0.0)] == to_rgb(styles["m2td3"].colour)


# -- pseudo-replicated seeds -------------------------------------------------------------------
def test_pseudo_replicated_seeds_are_not_drawn_as_independent_runs(tmp_path):
    copies = [_record(tmp_path, "Hopper-2", seed=s, digest="c" * 64, level=10.0) for s in (0, 1)]
    apart = [_record(tmp_path, "Hopper-2", seed=s, digest=f"{s}" * 64, level=10.0 + s)
             for s in (0, 1)]  # fmt: skip
    for records, independent in ((copies, False), (apart, True)):
        label = records[0].label
        fig = learning_curve_figure("Hopper-2", {label: records}).figure
        bands = [c for ax in fig.axes for c in ax.collections if isinstance(c, PolyCollection)]
        [legend] = _legend_texts(fig)
        if independent:
            assert bands and NOT_INDEPENDENT not in legend
        else:
            assert not bands  # no ± s.e. over copies of one policy
            assert f"{NOT_INDEPENDENT}: seeds 0, 1: one policy" in legend


# -- colours that do not depend on the rest of the report -------------------------------------
def test_a_configurations_colour_does_not_depend_on_the_other_configurations():
    alone = label_styles(["td3, 3k steps"])
    crowded = label_styles(["dr", "m2td3", "m3ddpg", "td3, 3k steps", "sb3-td3", "rarl-td3"])
    assert alone["td3, 3k steps"].colour == crowded["td3, 3k steps"].colour
    for external in ("sb3-td3", "cleanrl-ddpg"):
        few = label_styles([external], [external])[external].colour
        many = label_styles([external, "m2td3", "td3", "dr"], [external])[external].colour
        assert few == many
    assert label_styles(["dr", "m2td3"])["m2td3"].colour == label_styles(["m2td3"])["m2td3"].colour
