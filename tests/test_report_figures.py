"""Figures from hand-made grids: R(μ, ω) per ω value over training (seed Fig. 7), learning
curves, R(μ, ω) over Ω; and TensorBoard's tags."""

from __future__ import annotations

import numpy as np
from matplotlib.colors import to_rgba
from matplotlib.text import Text

from m2td3.reporting.figures import (
    ONE_CHECKPOINT,
    SHARED_SCALE,
    WORST_MARKER,
    Drawn,
    learning_curve_figure,
    omega_curve_data,
    omega_curve_figure,
    omega_landscape_figure,
    report_figures,
)
from m2td3.reporting.style import label_key, short_labels
from m2td3.reporting.tables import RunRecord, configuration_label
from m2td3.run_folder import RunFolder, TrainConfig
from m2td3.run_folder.grid import GridEvaluation
from m2td3.run_folder.summary import CurvePoint, EvaluationSummary
from m2td3.scenarios import get_scenario


def _grid(scenario: str, point_returns: np.ndarray) -> GridEvaluation:
    omegas = get_scenario(scenario).uncertainty_set.grid(2)
    returns = np.repeat(point_returns[:, None], 2, axis=1)  # two episodes, equal returns
    return GridEvaluation(scenario, omegas, returns, np.ones_like(returns), np.zeros(2),
                          np.ones(2), points_per_dim=2, seed=0)  # fmt: skip


def _point(scenario, step, worst, average, reference, points_per_dim, episodes=2):
    """A curve point of an evaluation summary (what the report reads of a checkpoint)."""
    omega = tuple(get_scenario(scenario).uncertainty_set.low)
    numbers = {"worst": worst, "average": average, "reference": reference}
    return CurvePoint(step, numbers, omega, scenario, "0" * 64, points_per_dim, episodes,
                      0)  # fmt: skip


def test_each_value_of_each_dimension_is_the_mean_over_the_points_sharing_it(tmp_path):
    run = RunFolder(tmp_path / "run")
    # Hopper-2 on a 2 × 2 grid, C order: (f0, m0), (f0, m1), (f1, m0), (f1, m1).
    _grid("Hopper-2", np.array([1.0, 3.0, 5.0, 7.0])).save(run.grid(100))
    _grid("Hopper-2", np.array([2.0, 2.0, 4.0, 8.0])).save(run.grid(200))
    points = tuple(_point("Hopper-2", step, 0.0, 0.0, 0.0, 2) for step in (100, 200))
    summary = EvaluationSummary("Hopper-2", "m2td3", 0, "paper", points, points[-1])
    record = RunRecord(run, "Hopper-2", "m2td3", 0, summary, "m2td3")
    steps, axes_values, marginals = omega_curve_data(record)
    assert steps == [100, 200] and len(axes_values) == 2
    np.testing.assert_allclose(marginals[0], [[2.0, 6.0], [2.0, 6.0]])  # by friction
    np.testing.assert_allclose(marginals[1], [[3.0, 5.0], [3.0, 5.0]])  # by torso mass
    drawn = omega_curve_figure("Hopper-2", "m2td3", [record])
    assert isinstance(drawn, Drawn) and drawn.stem == "omega_curves_Hopper-2__m2td3"
    paths = report_figures([record], tmp_path / "report").paths
    [path] = [p for p in paths if p.name.startswith("omega_curves")]
    assert path.name == "omega_curves_Hopper-2__m2td3.png" and path.stat().st_size > 0


# -- figures a paper can print (issue 20) ---------------------------------------------------------
def _evaluated(tmp_path, name, scenario, algorithm, seed, steps, level, external=False, **hp):
    """A record of a run (or an external policy) with a grid at each checkpoint of ``steps``;
    R(μ, ω) = level + step/1000 - |ω - ω_mid|, so the worst point is a corner of Ω."""
    run = RunFolder(tmp_path / name)
    omega_set = get_scenario(scenario).uncertainty_set
    omegas = omega_set.grid(3)
    middle = (omega_set.low + omega_set.high) / 2
    checkpoints = []
    for step in steps:
        value = level + step / 1000 - np.abs(omegas - middle).sum(axis=1) * (1 + seed / 10)
        returns = value[:, None]
        grid = GridEvaluation(
            scenario, omegas, returns, np.ones_like(returns), np.array([level]), np.ones(1), 3, 0
        )
        grid.save(run.grid(step))
        checkpoints.append(
            _point(scenario, step, grid.worst, grid.average, grid.reference, 3, episodes=1)
        )
    preset = "external" if external else "paper"
    summary = EvaluationSummary(
        scenario, algorithm, seed, preset, tuple(checkpoints), checkpoints[-1]
    )
    if external:
        label = f"{algorithm}, eval 3 pts × 1 ep, eval seed 0"
        return RunRecord(run, scenario, algorithm, 0, summary, label)
    config = TrainConfig.create(scenario, algorithm, seed=seed, steps=max(steps), overrides=hp)
    label = configuration_label(config, checkpoints[-1])
    return RunRecord(run, scenario, algorithm, seed, summary, label, config)


def _two_algorithms(tmp_path, scenario="Hopper-2", steps=(1000, 2000, 3000)):
    tuned = {"start_steps": 200, "hidden": (64, 64)}
    kinds = [("m2td3", 10.0, {}), ("td3", 5.0, {}), ("m2td3", 8.0, tuned)]
    records = [
        _evaluated(tmp_path, f"{alg}{seed}{len(hp)}", scenario, alg, seed, steps, level, **hp)
        for alg, level, hp in kinds
        for seed in (0, 1)
    ]
    return {label: [r for r in records if r.label == label] for label in {r.label for r in records}}


def test_short_labels_and_their_key():
    labels = [
        "m2td3, 3k steps, eval 3 pts × 1 ep, eval seed 0",
        "m2td3 [start_steps=200], 3k steps",
        "td3 (official-code)",
        "sb3-td3, eval 3 pts × 1 ep, eval seed 0",
    ]
    short = short_labels(labels)
    assert sorted(short.values()) == ["m2td3 #1", "m2td3 #2", "sb3-td3", "td3"]
    key = label_key(short)
    assert "m2td3 #2 = m2td3, 3k steps, eval 3 pts × 1 ep, eval seed 0" in key
    assert "td3 = td3 (official-code)" in key and len(key) == 4


def _legend_texts(fig) -> list[str]:
    return [t.get_text() for legend in fig.legends for t in legend.get_texts()]


def _figure_text(fig) -> str:
    return "\n".join(t.get_text() for t in fig.findobj(Text))


def test_learning_curves_have_markers_units_and_the_key_in_the_legend(tmp_path):
    configurations = _two_algorithms(tmp_path)
    drawn = learning_curve_figure("Hopper-2", configurations)
    assert isinstance(drawn, Drawn)
    fig = drawn.figure
    left, right = fig.axes
    assert left.get_ylabel() == "R_worst (return)" and right.get_ylabel() == "R_average (return)"
    assert left.get_xlabel() == "environment steps"
    curves = [line for line in left.lines if len(line.get_xdata()) == 3]
    assert len(curves) == 3 and all(line.get_marker() not in ("None", "", None) for line in curves)
    # two configurations of m2td3 share its colour, told apart by their markers
    styles = {(line.get_color(), line.get_marker()) for line in curves}
    assert len(styles) == 3 and len({colour for colour, _ in styles}) == 2
    # issue 41: the legend carries the key, each configuration's full label (not m2td3 #1)
    legend = [text.replace("\n", " ") for text in _legend_texts(fig)]
    assert sorted(legend) == sorted(f"{full} (n=2)" for full in configurations)
    assert not any("#" in text for text in legend)
    assert ONE_CHECKPOINT not in _figure_text(fig)
    width, _ = fig.get_size_inches()
    assert width <= 7.2


def test_one_checkpoint_is_a_marker_and_the_figure_says_so(tmp_path):
    record = _evaluated(tmp_path, "one", "InvertedPendulum-1", "m2td3", 0, [600], 3.0)
    drawn = learning_curve_figure("InvertedPendulum-1", {record.label: [record]})
    left = drawn.figure.axes[0]
    [point] = [line for line in left.lines if line.get_label().startswith("m2td3")]
    assert list(point.get_xdata()) == [600] and point.get_marker() == "o"
    assert left.get_xlim()[0] == 0  # the point at its step on an axis from 0, not alone
    assert f"{record.label} (n=1, {ONE_CHECKPOINT})" in _legend_texts(drawn.figure)
    assert "one evaluated checkpoint" in drawn.caption
    paths = report_figures([record], tmp_path / "report").paths
    [path] = [p for p in paths if p.name.startswith("learning_curves")]
    assert path.name == "learning_curves_InvertedPendulum-1.png" and path.stat().st_size > 0


def test_an_external_policy_is_a_level_not_training_step_0(tmp_path):
    ours = _evaluated(tmp_path, "ours", "InvertedPendulum-1", "m2td3", 0, [300, 600], 3.0)
    theirs = _evaluated(
        tmp_path, "sb3", "InvertedPendulum-1", "sb3-td3", 0, [0], 2.0, external=True
    )
    drawn = learning_curve_figure(
        "InvertedPendulum-1", {ours.label: [ours], theirs.label: [theirs]}
    )
    left = drawn.figure.axes[0]
    trained = [line for line in left.lines if line.get_label().startswith("m2td3")]
    assert trained and all(0 not in line.get_xdata() for line in trained)
    [level] = [line for line in left.lines if line.get_linestyle() == "--"]
    assert set(level.get_ydata()) == {theirs.summary.last.worst}
    assert list(level.get_xdata()) == [0, 1]  # axhline: axes coordinates, the whole width
    assert f"{theirs.label} (n=1, external)" in _legend_texts(drawn.figure)
    assert "not trained here" in drawn.caption


def _maps(fig):
    return [(ax, ax.collections[0]) for ax in fig.axes if ax.collections and ax.get_title()]


def test_heat_maps_share_one_colour_scale_with_a_labelled_bar(tmp_path):
    configurations = _two_algorithms(tmp_path)
    drawn = omega_landscape_figure("Hopper-2", configurations)
    fig = drawn.figure
    meshes = [mesh for _, mesh in _maps(fig)]
    assert len(meshes) == 3
    limits = {mesh.get_clim() for mesh in meshes}
    assert len(limits) == 1
    low, high = limits.pop()
    surfaces = [np.asarray(mesh.get_array()) for mesh in meshes]
    assert low == min(float(s.min()) for s in surfaces) and high == max(
        float(s.max()) for s in surfaces
    )
    bars = [ax.get_ylabel() for ax in fig.axes if "R(μ, ω)" in ax.get_ylabel()]
    assert bars == ["R(μ, ω), mean over seeds (return)"]
    assert SHARED_SCALE in drawn.caption
    titles = sorted(ax.get_title().split(":")[0] for ax, _ in _maps(fig))
    assert titles == ["m2td3 #1", "m2td3 #2", "td3"]
    # each panel's short title is keyed to its configuration in the figure's own legend
    legend = [text.replace("\n", " ") for text in _legend_texts(fig)]
    for title in titles:
        [entry] = [t for t in legend if t.startswith(f"{title}: ")]
        assert entry.removeprefix(f"{title}: ").rsplit(" (n=", 1)[0] in configurations


def test_the_worst_point_marker_is_visible_on_any_colour(tmp_path):
    configurations = _two_algorithms(tmp_path)
    fig = omega_landscape_figure("Hopper-2", configurations).figure
    omega_set = get_scenario("Hopper-2").uncertainty_set
    for ax, _ in _maps(fig):
        [marker] = [line for line in ax.lines if line.get_marker() == WORST_MARKER["marker"]]
        # white fill with a black edge: one of the two contrasts with every colour of the map
        assert to_rgba(marker.get_markerfacecolor()) == to_rgba("white")
        assert to_rgba(marker.get_markeredgecolor()) == to_rgba("black")
        # R(μ, ω) is lowest at Ω's lowest corner in these runs: every seed's worst is there
        assert (marker.get_xdata()[0], marker.get_ydata()[0]) == tuple(omega_set.low)


def test_one_dimensional_and_three_dimensional_landscapes_label_returns(tmp_path):
    one = _evaluated(tmp_path, "p", "InvertedPendulum-1", "m2td3", 0, [300], 3.0)
    fig = omega_landscape_figure("InvertedPendulum-1", {one.label: [one]}).figure
    [ax] = fig.axes
    assert ax.get_ylabel() == "R(μ, ω) (return)" and "a seed's worst ω" in _legend_texts(fig)
    three = _evaluated(tmp_path, "h3", "Hopper-3", "td3", 0, [300], 3.0)
    fig = omega_landscape_figure("Hopper-3", {three.label: [three]}).figure
    assert fig.axes[0].get_ylabel() == "R(μ, ω), mean over seeds (return)" and len(fig.axes) == 3
    paths = report_figures([one, three], tmp_path / "report").paths
    assert sorted(p.name for p in paths if p.name.startswith("omega_landscape")) == [
        "omega_landscape_Hopper-3.png",
        "omega_landscape_InvertedPendulum-1.png",
    ]


# -- TensorBoard: ω tags by parameter name, hparams, evaluation scalars ----------------------------
def _events(folder):
    """(file name, Event) of every record of the event files in ``folder`` (TFRecord framing)."""
    import struct

    from tensorboardX.proto import event_pb2

    events = []
    for path in sorted(folder.glob("events.out.tfevents.*")):
        data, i = path.read_bytes(), 0
        while i < len(data):
            (length,) = struct.unpack("<Q", data[i : i + 8])
            events.append((path.name, event_pb2.Event.FromString(data[i + 12 : i + 12 + length])))
            i += 12 + length + 4
    return events


def _scalars(folder) -> dict[str, list[tuple[int, float]]]:
    found: dict[str, list[tuple[int, float]]] = {}
    for _, event in _events(folder):
        for value in event.summary.value:
            if value.HasField("simple_value"):
                found.setdefault(value.tag, []).append((event.step, value.simple_value))
    return found


def test_tensorboard_names_omega_by_parameter_and_records_the_hparams(tmp_path):
    from m2td3.run_folder import RunLogger, write_json

    run = RunFolder(tmp_path / "run")
    config = TrainConfig.create("Hopper-2", "m2td3", steps=1000, overrides={"start_steps": 100})
    write_json(run.config, config.to_json())
    logger = RunLogger(run)
    logger.log("episode", 5, {"return": 1.5, "omega": np.array([0.5, 2.0])})
    logger.log("train", 10, {"candidate_omega": np.ones((3, 2)), "candidate_prob": np.ones(3) / 3})
    logger.close()
    tags = set(_scalars(run.tensorboard))
    assert {"episode/return", "episode/omega/world_friction", "episode/omega/torso_mass"} <= tags
    assert {"train/candidate_omega/2/torso_mass", "train/candidate_prob/2"} <= tags
    assert not any(tag.endswith("_0") or tag.endswith("/0_1") for tag in tags)

    def hparams() -> list[str]:
        return [
            v.metadata.plugin_data.content
            for _, e in _events(run.tensorboard)
            for v in e.summary.value
            if v.metadata.plugin_data.plugin_name == "hparams"
        ]

    assert len(hparams()) == 3  # experiment, session start, session end
    assert any(b"start_steps" in content and b"eval/R_worst" in content for content in hparams())
    RunLogger(run, resume_step=10).close()  # a resume does not record them again
    assert len(hparams()) == 3


def test_tensorboard_evaluation_scalars_per_checkpoint_replaced_by_a_new_evaluation(tmp_path):
    from m2td3.run_folder.logs import log_evaluation

    run = RunFolder(tmp_path / "run")
    first = [_point("Hopper-1", 100, 1.0, 2.0, 3.0, 2)]
    log_evaluation(run, first)
    log_evaluation(run, [*first, _point("Hopper-1", 200, 4.0, 5.0, 6.0, 2)])
    assert len(list(run.tensorboard.glob("*.evaluation"))) == 1
    scalars = _scalars(run.tensorboard)
    assert scalars["eval/R_worst"] == [(100, 1.0), (200, 4.0)]
    assert scalars["eval/R_ref"] == [(100, 3.0), (200, 6.0)]
