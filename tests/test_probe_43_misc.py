"""Issue 43, cases 7, 9, 14, 15, 16 and 18: each reproduced as the probe wrote it."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from helpers import run_cli

from m2td3.errors import M2TD3Error
from m2td3.run_folder import RunFolder, write_json


# -- case 7: an earlier version's demo marker lists no files: the folder is not the demo's --------
def test_a_demo_marker_without_a_file_list_keeps_the_users_files(tmp_path, capsys, monkeypatch):
    folder = tmp_path / "D"
    run = RunFolder(folder)
    write_json(run.config, {"version": 1})
    write_json(run.summary, {"steps": 10, "episodes": 1})
    (folder / "report").mkdir()
    (folder / "report" / "table.md").write_text("| the demo's |")
    (folder / "evaluation" / "mine").mkdir(parents=True)
    # an earlier version's demo.json: the folder it was made in, no list of the files it wrote
    write_json(run.demo_marker, {"created_by": "m2td3 demo", "run_dir": str(folder.resolve())})
    (folder / "report" / "notes.md").write_text("mine")
    (folder / "evaluation" / "mine" / "analysis.txt").write_text("mine too")

    def no_training(*args, **kwargs):
        raise AssertionError("the demo trained into a folder it refused")

    monkeypatch.setattr("m2td3.workflows.demo.train", no_training)
    code, _, err = run_cli(["demo", "--run-dir", str(folder)], capsys, monkeypatch)
    assert code == 2 and err.count("\n") == 1, err
    assert "refusing to replace" in err and "does not list the files" in err
    assert (folder / "report" / "notes.md").read_text() == "mine"
    assert (folder / "evaluation" / "mine" / "analysis.txt").read_text() == "mine too"


# -- case 9: names differing from ours only in case; the API's messages name the API's argument --
def test_a_name_differing_from_ours_only_in_case_is_refused():
    import custom_learner  # registers ddpg-dr

    import m2td3

    for name in ("TD3", "M2TD3", "Rarl-Trpo"):
        with pytest.raises(M2TD3Error, match="differs only in case from") as error:
            m2td3.register_algorithm(name, custom_learner.make_ddpg_dr)
        assert "\n" not in str(error.value)
    with pytest.raises(M2TD3Error, match="'td3' is one of ours"):
        m2td3.register_algorithm("td3", custom_learner.make_ddpg_dr)


def test_the_apis_seeds_refusal_names_the_apis_argument(tmp_path):
    import m2td3

    for seeds, shown in (([0, 0], "seeds=[0, 0] names seed 0 twice"),
                         ("0,0", "seeds='0,0' names a seed twice")):  # fmt: skip
        with pytest.raises(M2TD3Error) as error:
            m2td3.train("InvertedPendulum-1", steps=100, seeds=seeds, run_dir=tmp_path / "r")
        assert str(error.value) == shown and "--seeds" not in str(error.value)
    assert not (tmp_path / "r").exists()


def test_the_clis_seeds_refusal_names_its_flag(tmp_path, capsys, monkeypatch):
    args = ["train", "--scenario", "InvertedPendulum-1", "--steps", "100", "--seeds", "0,0",
            "--run-dir", str(tmp_path)]  # fmt: skip
    code, _, err = run_cli(args, capsys, monkeypatch)
    assert code == 2 and "--seeds '0,0' names a seed twice" in err


# -- case 14: a sweep of MODULE:NAME plans folders named by the registered run name --------------
def test_a_sweep_of_module_name_plans_folders_by_the_registered_name(tmp_path, capsys, monkeypatch):
    from m2td3.workflows.sweep import plan_sweep

    plan = plan_sweep(algorithms=["custom_learner:ddpg-dr"], scenarios=["InvertedPendulum-1"],
                      seeds="0-1", scale=0.001, root=tmp_path / "sweep")  # fmt: skip
    names = [job.name for job in plan.jobs]
    assert names == ["InvertedPendulum-1__ddpg-dr__s0", "InvertedPendulum-1__ddpg-dr__s1"]
    assert not any("custom_learner" in line for line in plan.job_lines)
    # the job's own spec still names the module, so the process it starts imports it
    train = plan.jobs[0].specs(tmp_path / "sweep")[0]
    assert train["settings"]["algorithm"] == "custom_learner:ddpg-dr"
    assert train["run_dir"].endswith("InvertedPendulum-1__ddpg-dr__s0")
    # an interrupted job resumes naming its module (a config.json never names code to import)
    (tmp_path / "sweep" / names[1]).mkdir(parents=True)
    (tmp_path / "sweep" / names[1] / "config.json").write_text("{}")
    resume = plan.jobs[1].specs(tmp_path / "sweep")[0]
    assert resume["kind"] == "train" and resume["resume_dir"] and resume["run_dir"] is None
    assert resume["settings"]["algorithm"] == "custom_learner:ddpg-dr"
    code, out, _ = run_cli(["sweep", "--algorithms", "custom_learner:ddpg-dr", "--scenarios",
                            "InvertedPendulum-1", "--scale", "0.001", "--root",
                            str(tmp_path / "cli"), "--dry-run"], capsys, monkeypatch)  # fmt: skip
    assert code == 0 and "InvertedPendulum-1__ddpg-dr__s0" in out and "custom_learner:" not in out


# -- case 15: a damaged replay buffer's message advises an action that works ---------------------
@pytest.fixture(scope="module")
def finished(tmp_path_factory) -> Path:
    """A tiny finished run with a saved state (a replay buffer to damage)."""
    from m2td3.run_folder import TrainConfig
    from m2td3.training.loop import train

    run_dir = tmp_path_factory.mktemp("finished") / "run"
    config = TrainConfig.create(
        "InvertedPendulum-1", "m2td3", steps=300, checkpoint_interval=150, state_interval=10_000,
        overrides={"start_steps": 100, "hidden": (8, 8), "batch_size": 16, "buffer_size": 1000},
    )  # fmt: skip
    train(config, run_dir)
    return run_dir


def test_a_damaged_replay_buffers_advice_works(finished, tmp_path, capsys, monkeypatch):
    import shutil

    from m2td3.run_folder.state import BUFFER

    copy = tmp_path / "copy"
    shutil.copytree(finished, copy)
    run = RunFolder(copy)
    run.summary.unlink()  # resumable
    buffer = run.latest_state_dir() / BUFFER
    original = buffer.read_bytes()
    buffer.write_bytes(original[: len(original) // 2])
    run.manifest_file.unlink()
    run.rebuild_manifest(10**9)  # the content check, not the checksum, finds the damage
    resume = ["train", "--resume", str(copy), "--no-progress"]
    code, _, err = run_cli(resume, capsys, monkeypatch)
    assert code == 2 and err.count("\n") == 1 and "corrupt replay buffer" in err, err
    assert "delete it" not in err and "recompute it" not in err.replace("cannot be recomputed", "")
    assert "restore the run's state folder from a copy" in err
    # deleting it, as the old message advised, only gives "missing replay buffer"
    buffer.unlink()
    code, _, err = run_cli(resume, capsys, monkeypatch)
    assert code == 2 and "missing replay buffer" in err
    # what the message advises works: the state restored from a copy resumes
    buffer.write_bytes(original)
    run.manifest_file.unlink()
    run.rebuild_manifest(10**9)
    code, _, err = run_cli(resume, capsys, monkeypatch)
    assert code == 0, err


# -- case 16: a crafted external.json: the run left out naming its file, nothing half-written ----
def _external_folder(folder: Path, label: str = "zero", scenario: str = "InvertedPendulum-1"):
    """What `m2td3 evaluate --policy` leaves: a grid, the evaluation summary, external.json."""
    from m2td3.run_folder.grid import GridEvaluation
    from m2td3.scenarios import get_scenario

    run = RunFolder(folder)
    omegas = get_scenario(scenario).uncertainty_set.grid(2)
    returns = np.array([[3.0], [5.0]])
    grid = GridEvaluation(scenario, omegas, returns, np.ones_like(returns), np.array([4.0]),
                          np.ones(1), 2, 0)  # fmt: skip
    grid.save(run.grid(0))
    point = {"step": 0, "worst": grid.worst, "average": grid.average,
             "reference": grid.reference, "worst_omega": grid.worst_omega.tolist(),
             "scenario": scenario, "policy_sha256": "1" * 64, "points_per_dim": 2,
             "episodes": 1, "seed": 0}  # fmt: skip
    write_json(run.evaluation_summary, {"scenario": scenario, "algorithm": label, "seed": 0,
                                        "preset": "external", "checkpoints": [point],
                                        "last": point, "search": None})  # fmt: skip
    write_json(run.external, {"policy": "p.py:act", "identity": "p", "label": label,
                              "policy_sha256": "1" * 64, "scenario": scenario,
                              "train_seed": 0})  # fmt: skip
    return run


def test_a_crafted_external_scenario_is_left_out_naming_its_file(tmp_path, capsys, monkeypatch):
    import shutil

    runs = tmp_path / "runs"
    _external_folder(runs / "good")
    shutil.copytree(runs / "good", runs / "crafted")
    record = json.loads((runs / "crafted" / "external.json").read_text())
    record["scenario"] = "../../../x"
    (runs / "crafted" / "external.json").write_text(json.dumps(record))
    out = tmp_path / "report"
    code, _, err = run_cli(["report", str(runs), "--out", str(out)], capsys, monkeypatch)
    assert code == 0, err
    left_out = (out / "table.md").read_text().split("Left out:", 1)[1]
    assert str(runs / "crafted") in left_out and "external.json" in left_out
    assert "unknown scenario '../../../x'" in left_out
    assert not [p for p in tmp_path.parent.rglob("x.*") if "report" not in p.parts]
    # the crafted run alone: one line naming its file, and no report written at all
    alone = tmp_path / "alone"
    shutil.copytree(runs / "crafted", alone / "crafted")
    code, _, err = run_cli(["report", str(alone), "--out", str(tmp_path / "r2")], capsys,
                           monkeypatch)  # fmt: skip
    assert code == 2 and err.count("\n") == 1 and str(alone / "crafted") in err, err
    assert not (tmp_path / "r2" / "table.md").exists()
    # an external.json whose scenario is not its summary's: left out as well
    record["scenario"] = "Hopper-1"
    (runs / "crafted" / "external.json").write_text(json.dumps(record))
    result = m2td3_report([runs], tmp_path / "r3")
    [item] = result["left_out"]
    assert "its evaluation summary is of 'InvertedPendulum-1'" in item.reason


def m2td3_report(paths, out):
    from m2td3.reporting.report import write_report

    return write_report(paths, out)


def test_a_failing_figure_leaves_no_half_written_report(tmp_path, monkeypatch):
    _external_folder(tmp_path / "run")

    def broken(*args, **kwargs):
        raise M2TD3Error("a figure failed")

    monkeypatch.setattr("m2td3.reporting.figures.omega_landscape_figure", broken)
    with pytest.raises(M2TD3Error, match="a figure failed"):
        m2td3_report([tmp_path / "run"], tmp_path / "report")
    assert not [p.name for p in (tmp_path / "report").glob("*") if not p.name.startswith(".")]
