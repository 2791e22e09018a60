"""Every run folder records how it was made (issue 41, item 1): the API call or command line, the
m2td3 version, the git commit of a checkout, the versions that decide the bits, Python, the
processor and the time, per training session; each grid the same of the process that made it.
``m2td3 show`` prints it with the settings, the status and the tags; ``m2td3 verify`` names a
recorded version that differs from the installed one."""

from __future__ import annotations

import json
import shutil
import subprocess
from importlib import metadata
from pathlib import Path

import pytest
from helpers import run_cli

import m2td3
from m2td3.errors import M2TD3Error
from m2td3.run_folder.grid import GridEvaluation
from m2td3.run_folder.provenance import check_tags, read_provenance
from m2td3.workflows.show import show

SMALL = {"hidden": (8, 8), "start_steps": 50, "batch_size": 16}


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    """A tiny run, stopped at its first checkpoint, resumed to its end, then evaluated."""
    root = tmp_path_factory.mktemp("provenance")

    def stop_at_first(snapshot):
        return "stop" if snapshot.event == "checkpoint" else None

    run = m2td3.train("InvertedPendulum-1", "td3", steps=300, seed=0, run_dir=root / "run",
                      checkpoint_interval=100, log_interval=100, tags=["baseline", "smoke"],
                      callbacks=[stop_at_first], **SMALL)  # fmt: skip
    assert not run.finished
    run.resume(tags=["resumed"])
    run.evaluate(points=2, episodes=1)
    return run


def test_each_training_session_records_its_call_versions_checkout_and_machine(trained):
    record = read_provenance(trained.path)
    assert [s["event"] for s in record["sessions"]] == ["train", "resume"]
    first, second = record["sessions"]
    assert first["invocation"]["api"] == "m2td3.train"
    assert first["invocation"]["arguments"]["steps"] == 300
    assert first["invocation"]["arguments"]["tags"] == ["baseline", "smoke"]
    assert second["invocation"]["api"] == "m2td3.Run.resume"
    for name in ("jax", "jaxlib", "mujoco", "gymnasium", "numpy"):
        assert first["versions"][name] == metadata.version(name)
    assert first["versions"]["m2td3"] == m2td3.__version__
    assert first["python"].count(".") == 2 and first["processor"] and first["time"].endswith("Z")
    top = Path(m2td3.__file__).resolve().parents[2]
    commit = subprocess.run(["git", "rev-parse", "HEAD"], cwd=top, capture_output=True,
                            text=True, check=False).stdout.strip()  # fmt: skip
    if commit:  # run from this checkout
        assert first["git"]["commit"] == commit
        assert isinstance(first["git"]["dirty"], bool)
    assert record["tags"] == ["baseline", "smoke", "resumed"]


def test_a_grid_records_the_process_that_made_it(trained):
    grid = GridEvaluation.load(trained.folder.grid(300))
    made = grid.meta["provenance"]
    assert made["invocation"]["api"] == "m2td3.Run.evaluate"
    assert made["invocation"]["arguments"]["points"] == 2
    assert made["versions"]["jax"] == metadata.version("jax")


def test_show_prints_settings_status_tags_and_provenance(trained, capsys, monkeypatch):
    shown = show(trained.path)
    assert shown["status"]["finished"] and shown["status"]["steps_done"] == 300
    assert shown["status"]["checkpoints"] == [100, 200, 300]
    assert shown["status"]["training_held_by"] is None
    assert shown["tags"] == ["baseline", "smoke", "resumed"]
    assert [row["step"] for row in shown["evaluations"]] == [300]
    status, out, _ = run_cli(["show", str(trained.path)], capsys, monkeypatch)
    assert status == 0
    assert "td3 on InvertedPendulum-1, preset paper, seed 0, 300 steps" in out
    assert "status: finished, 300 of 300 steps done" in out
    assert "tags: baseline, smoke, resumed" in out
    assert "step 300: R_worst" in out
    assert "made by: m2td3.Run.evaluate(" in out  # the evaluation's provenance
    assert "1. train" in out and "2. resume" in out
    assert f"jax {metadata.version('jax')}" in out


def test_verify_names_a_changed_jax_version(trained, tmp_path, capsys, monkeypatch):
    copy = tmp_path / "copy"
    shutil.copytree(trained.path, copy)
    record = json.loads((copy / "provenance.json").read_text())
    record["sessions"][-1]["versions"]["jax"] = "0.4.1-elsewhere"
    (copy / "provenance.json").write_text(json.dumps(record))
    status, out, _ = run_cli(["verify", str(copy)], capsys, monkeypatch)
    assert status == 0  # the files are intact: the difference is named, not an error
    assert f"jax 0.4.1-elsewhere (recorded) → {metadata.version('jax')} (here)" in out
    status, out, _ = run_cli(["verify", str(trained.path)], capsys, monkeypatch)
    assert "(recorded)" not in out  # the same installation: nothing to name


def test_the_command_line_records_its_argv(tmp_path, capsys, monkeypatch):
    args = ["train", "--scenario", "InvertedPendulum-1", "--algorithm", "td3", "--steps", "1e2",
            "--checkpoint-interval", "100", "--log-interval", "100", "--set", "hidden=8,8",
            "--set", "start_steps=50", "--set", "batch_size=16", "--run-dir",
            str(tmp_path / "cli"), "--tag", "from-cli", "--no-progress"]  # fmt: skip
    status, _, err = run_cli(args, capsys, monkeypatch)
    assert status == 0, err
    record = read_provenance(tmp_path / "cli")
    assert record["sessions"][0]["invocation"]["argv"] == ["m2td3", *args]
    assert record["tags"] == ["from-cli"]
    assert json.loads((tmp_path / "cli" / "config.json").read_text())["steps"] == 100  # 1e2


@pytest.mark.parametrize("bad", ["", "a,b", "line\nbreak", 3])
def test_bad_tags_are_one_line(bad):
    with pytest.raises(M2TD3Error, match="tags are non-empty words"):
        check_tags([bad])


def test_tensorboard_is_installed_with_the_package_and_reads_the_run(trained):
    """Issue 41, item 3: `tensorboard --logdir runs` works after installing m2td3."""
    requirements = metadata.requires("m2td3") or []
    import re
    import sys

    names = {re.split(r"[<>=!~;\[ ]", r, maxsplit=1)[0] for r in requirements if ";" not in r}
    assert "tensorboard" in names  # a dependency, not an extra

    from tensorboard.backend.event_processing.event_multiplexer import EventMultiplexer

    assert (Path(sys.executable).parent / "tensorboard").exists()  # the console script
    events = EventMultiplexer().AddRunsFromDirectory(str(trained.path)).Reload()
    tags = set()
    for run_name in events.Runs():
        tags |= set(events.Runs()[run_name].get("scalars", []))
    assert {"train/critic_loss", "episode/return", "eval/R_worst"} <= tags


def test_a_finished_demo_with_its_provenance_is_the_demos_to_replace(trained, tmp_path):
    """provenance.json is a run folder's own file: a later demo still replaces its own run."""
    from m2td3.workflows.demo import _write_marker, clear_demo_folder

    demo = tmp_path / "demo"
    shutil.copytree(trained.path, demo)
    assert (demo / "provenance.json").is_file()
    _write_marker(demo)
    clear_demo_folder(demo)
    assert not demo.exists()
