"""Figures a journal accepts (issue 31, item 6), and the report's per-seed CSV and lock (item 7):
from evaluated run folders written by hand, so every number a figure shows is known."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np
import pytest
from helpers import lock_held_by_another_process, run_cli
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.colors import to_rgb
from matplotlib.text import Text

from m2td3.errors import M2TD3Error
from m2td3.reporting import figures
from m2td3.reporting.figures import (
    Drawn,
    Skip,
    candidate_figure,
    cell_edges,
    learning_curve_figure,
    omega_curve_data,
    omega_curve_figure,
    omega_landscape_figure,
    omega_ticks,
    styles_of,
)
from m2td3.reporting.report import CAPTIONS, PER_SEED_CSV, write_report
from m2td3.reporting.style import FORMATS, PALETTE, label_styles, parse_formats
from m2td3.reporting.tables import find_runs
from m2td3.run_folder import ReportFolder, RunFolder, TrainConfig, write_bytes, write_json
from m2td3.run_folder.grid import GridEvaluation
from m2td3.scenarios import get_scenario

DOCS = Path(__file__).resolve().parent.parent / "docs"
STEPS = (1000, 2000)
#: R(μ, ω) of the two m2td3 seeds on Hopper-2's 2 × 2 grid at the last checkpoint, grid order
#: (friction, mass): (0.1, 0.1), (0.1, 3), (3, 0.1), (3, 3). Seed 0 is worst at the first
#: point, seed 1 at the second: R_worst = (10 + 20) / 2 = 15, but the lowest value of the mean
#: over seeds is 35 (at the second point): the number the figures once called "worst".
M2TD3_LAST = {0: [10.0, 50.0, 60.0, 70.0], 1: [80.0, 20.0, 60.0, 70.0]}


def _write_run(root, scenario, algorithm, seed, returns_by_step, external=None, candidates=False):
    """A finished run folder (or, with ``external``, an `evaluate --policy` folder of that
    label) whose grid at each step has the given R(μ, ω) per point (one episode each)."""
    omega_set = get_scenario(scenario).uncertainty_set
    if external:
        run = RunFolder(root / "external" / f"{scenario}__{external}__s{seed}")
    else:
        run = RunFolder(root / f"{scenario}__{algorithm}__s{seed}")
        config = TrainConfig.create(scenario, algorithm, seed=seed, steps=max(returns_by_step))
        write_json(run.config, config.to_json())
        write_json(run.summary, {"steps": config.steps, "episodes": 1, "last_episode_returns": []})
    curve = []
    for step, point_returns in sorted(returns_by_step.items()):
        omegas = omega_set.grid(2)
        returns = np.asarray(point_returns, float)[:, None]
        grid = GridEvaluation(scenario, omegas, returns, np.ones_like(returns, int),
                              np.array([100.0]), np.ones(1, int), 2, 0)  # fmt: skip
        grid.save(run.grid(step))
        curve.append({"step": step, "worst": grid.worst, "average": grid.average,
                      "reference": grid.reference, "worst_omega": grid.worst_omega.tolist(),
                      "scenario": scenario, "policy_sha256": "0" * 64, "points_per_dim": 2,
                      "episodes": 1, "seed": 0})  # fmt: skip
    write_json(run.evaluation_summary, {
        "scenario": scenario, "algorithm": external or algorithm, "seed": seed,
        "preset": "external" if external else "paper", "checkpoints": curve, "last": curve[-1],
        "search": None,
    })  # fmt: skip
    if external:
        write_json(run.external, {"policy": "p.py:act", "identity": "p", "label": external,
                                  "policy_sha256": "0" * 64, "scenario": scenario,
                                  "train_seed": seed})  # fmt: skip
    if candidates:
        span = omega_set.high - omega_set.low
        log = "".join(
            json.dumps({"kind": "train", "step": s,
                        "candidate_omega": (omega_set.low + span * [[0.2], [0.5], [0.8]]).tolist(),
                        "candidate_prob": [0.5, 0.3, 0.2], "worst_candidate": s // 100 % 3})
            + "\n"
            for s in range(100, max(returns_by_step) + 1, 100)
        )  # fmt: skip
        write_bytes(run.metrics, log.encode())
    return run


@pytest.fixture(scope="module")
def runs(tmp_path_factory) -> Path:
    """Hopper-2 (2-D): m2td3 and td3, two seeds, two checkpoints; an external policy with two
    train seeds. InvertedPendulum-1 (1-D): the same m2td3 and the external policy. HalfCheetah-2:
    the external policy alone (no training step: no learning curve to draw)."""
    root = tmp_path_factory.mktemp("journal") / "runs"
    for seed, last in M2TD3_LAST.items():
        early = [v - 5.0 for v in last]
        _write_run(root, "Hopper-2", "m2td3", seed, {1000: early, 2000: last}, candidates=True)
        td3 = [30.0 + seed, 40.0, 50.0, 60.0]
        _write_run(root, "Hopper-2", "td3", seed, {1000: td3, 2000: [v + 5 for v in td3]})
        _write_run(root, "Hopper-2", "", seed, {0: [5.0 + seed, 6.0, 7.0, 8.0]}, "sb3-td3")
        pendulum = {1000: [40.0 + seed, 50.0], 2000: [45.0 + seed, 60.0]}
        _write_run(root, "InvertedPendulum-1", "m2td3", seed, pendulum)
    _write_run(root, "InvertedPendulum-1", "", 0, {0: [20.0, 30.0]}, "sb3-td3")
    _write_run(root, "HalfCheetah-2", "", 0, {0: [1.0, 2.0, 3.0, 4.0]}, "sb3-td3")
    return root


@pytest.fixture(scope="module")
def report(runs, tmp_path_factory):
    """``write_report`` in PNG, PDF and SVG into a folder holding an earlier report's figure of
    what now has nothing to show."""
    out = tmp_path_factory.mktemp("journal") / "report"
    out.mkdir()
    (out / "learning_curves_HalfCheetah-2.png").write_bytes(b"stale")
    (out / "learning_curves_HalfCheetah-2.pdf").write_bytes(b"stale")
    return write_report([runs], out, formats="png,pdf,svg")


@pytest.fixture(scope="module")
def records(runs):
    found, left_out = find_runs([runs])
    assert not left_out
    return found


def _group(records, scenario):
    groups: dict[str, list] = {}
    for record in records:
        if record.scenario == scenario:
            groups.setdefault(record.label, []).append(record)
    return groups


def _label(records, scenario, algorithm):
    [label] = {r.label for r in records if r.scenario == scenario and r.algorithm == algorithm}
    return label


def _drawn(records) -> list[Drawn]:
    """Every figure the report draws of these records (the builders, not the files)."""
    styles = styles_of(records)
    found = []
    for scenario in ("Hopper-2", "InvertedPendulum-1", "HalfCheetah-2"):
        groups = _group(records, scenario)
        found += [learning_curve_figure(scenario, groups, styles)]
        found += [omega_landscape_figure(scenario, groups, styles)]
        found += [omega_curve_figure(scenario, a, g, styles) for a, g in groups.items()]
    found += [candidate_figure(r, styles) for r in records]
    return [d for d in found if isinstance(d, Drawn)]


# -- heat-map cells bounded by Ω -------------------------------------------------------------------
def test_heat_map_cells_end_at_the_bounds_of_omega_with_ticks_at_grid_values(records):
    omega_set = get_scenario("Hopper-2").uncertainty_set  # [0.1, 3] × [0.1, 3]
    fig = omega_landscape_figure("Hopper-2", _group(records, "Hopper-2")).figure
    panels = [ax for ax in fig.axes if ax.collections and ax.get_title()]
    assert len(panels) == 3
    for ax in panels:
        edges = ax.collections[0].get_coordinates()  # (rows + 1, columns + 1, 2)
        np.testing.assert_allclose(edges[0, :, 0], [0.1, 1.55, 3.0])  # never below 0.1
        np.testing.assert_allclose(edges[:, 0, 1], [0.1, 1.55, 3.0])
        assert ax.get_xlim() == (0.1, 3.0) and ax.get_ylim() == (0.1, 3.0)
        np.testing.assert_allclose(ax.get_xticks(), omega_set.grid_axes(2)[0])
        np.testing.assert_allclose(ax.get_yticks(), omega_set.grid_axes(2)[1])


def test_cells_and_ticks_of_a_larger_grid_stay_inside_omega():
    values = np.linspace(0.1, 3.0, 10)
    edges = cell_edges(values, 0.1, 3.0)
    assert edges[0] == 0.1 and edges[-1] == 3.0 and len(edges) == 11
    np.testing.assert_allclose(edges[1:-1], (values[1:] + values[:-1]) / 2)
    ticks, labels = omega_ticks(values, 0.1, 3.0)
    assert ticks and all(0.1 <= t <= 3.0 for t in ticks)  # round numbers inside Ω
    assert all(abs(t * 2 - round(t * 2)) < 1e-9 for t in ticks) and labels[0] == f"{ticks[0]:g}"
    assert omega_ticks(values[:4], 0.1, 3.0)[0] == list(values[:4])  # few points: the values


def test_one_dimensional_and_three_dimensional_omega_axes_end_at_the_bounds(records, tmp_path):
    fig = omega_landscape_figure("InvertedPendulum-1", _group(records, "InvertedPendulum-1"))
    [ax] = fig.figure.axes
    assert ax.get_xlim() == (1.0, 31.0) and list(ax.get_xticks()) == [1.0, 31.0]
    omega_set = get_scenario("Hopper-3").uncertainty_set
    _write_run(tmp_path, "Hopper-3", "td3", 0, {500: list(range(8))})
    [record] = find_runs([tmp_path])[0]
    axes = omega_landscape_figure("Hopper-3", {record.label: [record]}).figure.axes
    for j, ax in enumerate(axes):
        assert ax.get_xlim() == (omega_set.low[j], omega_set.high[j])


# -- one definition of "worst" ---------------------------------------------------------------------
def test_every_r_worst_is_the_tables_mean_of_per_seed_minima(report, records):
    out = report["out_dir"]
    label = _label(records, "Hopper-2", "m2td3")
    [row] = [r for r in report["rows"] if (r["scenario"], r["algorithm"]) == ("Hopper-2", label)]
    assert row["worst"] == 15.0  # (10 + 20) / 2, not 35 = min of the mean map
    fig = omega_landscape_figure("Hopper-2", _group(records, "Hopper-2")).figure
    short = styles_of(records)[label].short
    [title] = [ax.get_title() for ax in fig.axes if ax.get_title().startswith(f"{short}:")]
    assert title.splitlines()[0] == f"{short}: R_worst 15.0"  # then R_ref (issue 41)
    # both seeds' worst points are starred, not the mean map's lowest cell alone
    [panel] = [ax for ax in fig.axes if ax.get_title() == title]
    stars = {
        (line.get_xdata()[0], line.get_ydata()[0])
        for line in panel.lines
        if line.get_marker() == "*"
    }
    assert stars == {(0.1, 0.1), (0.1, 3.0)}
    # the learning curve's last R_worst is the table's too
    curves = learning_curve_figure("Hopper-2", _group(records, "Hopper-2")).figure
    [line] = [ln for ln in curves.axes[0].lines if ln.get_label() == short]
    assert list(line.get_xdata()) == [1000, 2000] and line.get_ydata()[-1] == 15.0
    # the 1-D landscape's R_worst line is the table's mean of minima as well
    pendulum = _label(records, "InvertedPendulum-1", "m2td3")
    [p_row] = [
        r
        for r in report["rows"]
        if (r["scenario"], r["algorithm"]) == ("InvertedPendulum-1", pendulum)
    ]
    ax = omega_landscape_figure("InvertedPendulum-1", _group(records, "InvertedPendulum-1"))
    levels = {
        float(ln.get_ydata()[0]) for ln in ax.figure.axes[0].lines if ln.get_linestyle() == ":"
    }
    assert p_row["worst"] in levels
    # each is labelled with what it is: under the table, in the captions
    assert "R_worst: per run (training seed), the lowest R(μ, ω)" in (out / "table.md").read_text()
    captions = (out / CAPTIONS).read_text()
    assert (
        "R_worst: per run (training seed), the lowest R(μ, ω) over the evaluation grid" in captions
    )
    assert "every figure and table of the report uses this one definition" in captions


# -- --format png,pdf,svg --------------------------------------------------------------------------
MAGIC = {"png": b"\x89PNG", "pdf": b"%PDF", "svg": b"<?xml"}


def test_every_figure_in_every_format_asked_for(report):
    out = report["out_dir"]
    paths = report["figures"]
    stems = {p.name.rsplit(".", 1)[0] for p in paths}
    assert {p.suffix for p in paths} == {".png", ".pdf", ".svg"}
    assert len(paths) == 3 * len(stems)
    for path in paths:
        assert path.read_bytes().startswith(MAGIC[path.suffix[1:]]), path
    pdf = (out / "learning_curves_Hopper-2.pdf").read_bytes()
    assert b"/FontFile2" in pdf and b"/Type3" not in pdf  # TrueType text, as journals ask
    assert not list(out.glob(".*tmp*"))  # no temporary file left


def test_the_same_figure_gives_the_same_bytes_in_every_format(records, tmp_path):
    from m2td3.reporting.style import save_figure

    groups = _group(records, "Hopper-2")
    files = [
        save_figure(omega_landscape_figure("Hopper-2", groups).figure, tmp_path / name, FORMATS)
        for name in ("a", "b")
    ]
    for first, second in zip(*files):
        assert first.read_bytes() == second.read_bytes(), first.suffix  # no dates, no random ids


def test_formats_are_checked_and_png_is_the_default(runs, tmp_path):
    assert parse_formats("png,PDF, svg,png") == ("png", "pdf", "svg")
    assert parse_formats(["svg"]) == ("svg",)
    with pytest.raises(M2TD3Error, match=r"--format takes png, pdf, svg .*got 'tiff'") as error:
        write_report([runs], tmp_path / "bad", formats="png,tiff")
    assert "\n" not in str(error.value) and not (tmp_path / "bad").exists()
    default = write_report([runs], tmp_path / "default")
    assert {p.suffix for p in default["figures"]} == {".png"}


def test_the_command_line_takes_format(runs, tmp_path, capsys, monkeypatch):
    out = tmp_path / "cli"
    code, _, err = run_cli(["report", str(runs), "--out", str(out), "--format", "svg,pdf"],
                           capsys, monkeypatch)  # fmt: skip
    assert code == 0, err
    assert (out / "omega_landscape_Hopper-2.svg").is_file()
    assert (out / "omega_landscape_Hopper-2.pdf").is_file()
    assert not list(out.glob("*.png"))
    code, _, err = run_cli(["report", str(runs), "--out", str(out), "--format", "gif"],
                           capsys, monkeypatch)  # fmt: skip
    assert code != 0 and "--format takes png, pdf, svg" in err


# -- captions beside the images, not baked into them ----------------------------------------------
def test_captions_md_describes_every_figure_and_no_figure_carries_a_footnote(report, records):
    out = report["out_dir"]
    captions = (out / CAPTIONS).read_text()
    stems = sorted({p.name.rsplit(".", 1)[0] for p in report["figures"]})
    for stem in stems:
        section = captions.split(f"\n## {stem}\n", 1)[1].split("\n## ", 1)[0]
        assert f"`{stem}.png`, `{stem}.pdf`, `{stem}.svg`" in section
        assert len(section.split("\n\n")[-1].strip()) > 80  # a caption, not a title
    for label, style in styles_of(records).items():  # the key: short label, colour, label
        assert f"| {style.short} | {style.colour} | {label} |" in captions
    for drawn in _drawn(records):
        texts = [t.get_text() for t in drawn.figure.findobj(Text) if t.get_text()]
        assert not any("`" in t for t in texts), drawn.stem  # no Markdown in an image
        legend = {t.get_text() for lg in drawn.figure.legends for t in lg.get_texts()}
        legend |= {lg.get_title().get_text() for lg in drawn.figure.legends}
        # no footnote: beyond the legend (whose entries are the labels, wrapped when long),
        # a text is a line, or a panel's title and its R_ref
        assert all(t.count("\n") <= 1 for t in texts if t not in legend), drawn.stem
        title = drawn.figure.get_suptitle()
        assert title and len(title) <= 72, drawn.stem  # one short line, never broken


# -- figures with nothing to show ------------------------------------------------------------------
def test_a_figure_with_nothing_to_show_is_skipped_with_one_line(report, records):
    out = report["out_dir"]
    assert not list(out.glob("learning_curves_HalfCheetah-2.*"))  # the stale ones removed too
    assert (out / "omega_landscape_HalfCheetah-2.png").is_file()  # its grid is something
    [note] = [n for n in report["notes"] if "learning_curves_HalfCheetah-2" in n]
    assert "\n" not in note and "only policies evaluated with `evaluate --policy`" in note
    assert f"- {note}" in (out / CAPTIONS).read_text()
    skipped = learning_curve_figure("HalfCheetah-2", _group(records, "HalfCheetah-2"))
    assert isinstance(skipped, Skip) and skipped.stems == ("learning_curves_HalfCheetah-2",)


def test_one_checkpoint_runs_have_no_omega_curves_and_one_note_per_scenario(tmp_path):
    for algorithm in ("m2td3", "td3"):
        _write_run(tmp_path / "runs", "Hopper-2", algorithm, 0, {500: [1.0, 2.0, 3.0, 4.0]})
    result = write_report([tmp_path / "runs"], tmp_path / "out")
    assert not list((tmp_path / "out").glob("omega_curves_*"))
    [note] = [n for n in result["notes"] if n.startswith("omega_curves")]
    assert note.startswith("omega_curves (Hopper-2): not drawn for m2td3, td3: fewer than 2")


# -- one colour per configuration, everywhere ------------------------------------------------------
def _line_colours(fig) -> dict[str, tuple]:
    """Legend entry (the configuration's full label) -> its line's colour; entries without a
    drawn handle (a heat map's key) left out."""
    found = {}
    for legend in fig.legends:
        for text, handle in zip(legend.get_texts(), legend.legend_handles):
            if handle.get_linestyle() in ("None", "none") and handle.get_marker() in ("None", ""):
                continue
            label = text.get_text().replace("\n", " ").rsplit(" (n=", 1)[0]
            found[label] = to_rgb(handle.get_color())
    return found


def test_a_configuration_has_one_colour_in_every_figure(records):
    styles = styles_of(records)
    external = _label(records, "Hopper-2", "sb3-td3")
    assert styles[external].external and styles[external].linestyle == "--"
    seen: dict[str, set] = {}
    for scenario in ("Hopper-2", "InvertedPendulum-1"):
        groups = _group(records, scenario)
        for fig in (learning_curve_figure(scenario, groups, styles).figure,
                    omega_landscape_figure(scenario, groups, styles).figure):  # fmt: skip
            for short, colour in _line_colours(fig).items():
                seen.setdefault(short, set()).add(colour)
    by_label = {label: to_rgb(s.colour) for label, s in styles.items()}
    seen = {label: colours for label, colours in seen.items() if label in by_label}  # not ☆
    assert len(seen) >= 3  # m2td3 (in both scenarios), td3, sb3-td3
    assert all(colours == {by_label[label]} for label, colours in seen.items())
    # our algorithms take the first colours whatever else a report holds: m2td3 the first
    assert label_styles(["td3", "m2td3", "sb3-td3"])["m2td3"].colour == PALETTE[0]


def test_the_interval_plot_takes_the_reports_colours(records):
    from m2td3.reporting import robust_stats as rs

    styles = styles_of(records)
    labels = [_label(records, "Hopper-2", a) for a in ("m2td3", "td3", "sb3-td3")]
    scores = {label: np.array([[1.0 + i], [2.0 + i]]) for i, label in enumerate(labels)}
    figure = rs.interval_plot(rs.robust_statistics(scores, ["Hopper-2"], reps=100), styles)
    bars = [to_rgb(patch.get_facecolor()) for patch in figure.axes[0].patches]
    assert bars == [to_rgb(styles[label].colour) for label in labels]


# -- legends outside the data ----------------------------------------------------------------------
def test_no_legend_covers_an_axes_or_leaves_the_figure(records):
    checked = 0
    for drawn in _drawn(records):
        fig = drawn.figure
        FigureCanvasAgg(fig).draw()
        legends = [*fig.legends, *(ax.get_legend() for ax in fig.axes if ax.get_legend())]
        assert all(legend in fig.legends for legend in legends), drawn.stem  # none on an axes
        for legend in fig.legends:
            box = legend.get_window_extent()
            for ax in fig.axes:
                if ax.get_visible():
                    assert not box.overlaps(ax.get_window_extent()), drawn.stem
            assert fig.bbox.contains(box.x0, box.y0) and fig.bbox.contains(box.x1, box.y1)
            checked += 1
    assert checked >= 5


# -- omega_curves: the mean over seeds -------------------------------------------------------------
def test_omega_curves_are_the_mean_over_seeds(records):
    label = _label(records, "Hopper-2", "m2td3")
    group = _group(records, "Hopper-2")[label]
    drawn = omega_curve_figure("Hopper-2", label, group)
    assert drawn.stem == "omega_curves_Hopper-2__m2td3" and "n=2" in drawn.figure.get_suptitle()
    per_seed = np.array([omega_curve_data(r)[2][0] for r in group])  # (seeds, steps, values)
    ax = drawn.figure.axes[0]
    lines = [line for line in ax.lines if line.get_marker() == "o"]
    assert len(lines) == 2  # one per friction value
    for i, line in enumerate(lines):
        assert list(line.get_xdata()) == list(STEPS)
        np.testing.assert_allclose(line.get_ydata(), per_seed[:, :, i].mean(axis=0))
    # at the last step, friction 0.1: seed 0 (10 + 50) / 2 = 30, seed 1 (80 + 20) / 2 = 50
    assert lines[0].get_ydata()[-1] == 40.0
    assert ax.collections  # the band: ± standard error over the two seeds


def test_the_report_and_its_files_are_documented():
    text = (DOCS / "evaluation.md").read_text()
    names = ("learning_curves_<scenario>", "omega_landscape_<scenario>", "candidates_<run",
             "omega_curves_<scenario>__<label>", CAPTIONS, PER_SEED_CSV, "--format")  # fmt: skip
    for name in names:
        assert name in text, name
    assert all(f in text for f in FORMATS)


# -- item 7: the per-seed table and no stale lock --------------------------------------------------
def test_the_per_seed_csv_has_one_row_per_run_with_the_tables_column_names(report, records):
    out = report["out_dir"]
    table = list(csv.DictReader((out / "table.csv").open()))
    per_seed = list(csv.DictReader((out / PER_SEED_CSV).open()))
    assert len(per_seed) == len(records)
    assert list(per_seed[0])[:6] == ["scenario", "algorithm", "seed", "worst", "average",
                                     "reference"]  # fmt: skip
    for row in table:
        runs = [
            r
            for r in per_seed
            if (r["scenario"], r["algorithm"]) == (row["scenario"], row["algorithm"])
        ]
        assert len(runs) == int(row["seeds"])
        for metric in ("worst", "average", "reference"):  # table.csv: the mean of these
            assert np.mean([float(r[metric]) for r in runs]) == pytest.approx(float(row[metric]))
    label = _label(records, "Hopper-2", "m2td3")
    mine = sorted((r["seed"], float(r["worst"]), r["worst_omega"]) for r in per_seed
                  if (r["scenario"], r["algorithm"]) == ("Hopper-2", label))  # fmt: skip
    assert mine == [("0", 10.0, "0.1 0.1"), ("1", 20.0, "0.1 3")]


def test_no_lock_is_left_in_the_report_folder(report, runs, tmp_path, monkeypatch):
    assert not (report["out_dir"] / ".lock").exists()

    def broken(*args, **kwargs):
        raise M2TD3Error("a figure failed")

    monkeypatch.setattr("m2td3.reporting.report.draw_figures", broken)
    with pytest.raises(M2TD3Error, match="a figure failed"):
        write_report([runs], tmp_path / "failed")
    # every table and figure is made before any is written: no half-written report (issue 43)
    assert not (tmp_path / "failed" / "table.md").exists()
    assert not (tmp_path / "failed" / ".lock").exists()


def test_a_report_folder_in_use_is_refused_and_its_lock_kept(runs, tmp_path):
    folder = ReportFolder(tmp_path / "busy")
    with lock_held_by_another_process(folder.lock_file) as holder:
        with pytest.raises(M2TD3Error, match=f"in use by process {holder.pid}"):
            write_report([runs], folder.root)
        assert folder.lock_file.is_file()  # the holder's: not removed under it
    assert not (folder.root / "table.md").exists()


def test_the_figures_module_draws_no_pyplot_state():
    # Figures are plain matplotlib Figures: no pyplot figure manager to leak across a report.
    assert "pyplot" not in Path(figures.__file__).read_text()
