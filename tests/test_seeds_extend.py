"""Several seeds with learning curves and callbacks (issue 41, item 5), a run extended to a larger
budget (item 4), and the frictions of item 7 that are not figures."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time

import pytest
from helpers import lock_held_by_another_process, run_cli

import m2td3
from m2td3.errors import M2TD3Error
from m2td3.run_folder import RunFolder, read_metrics
from m2td3.run_folder.provenance import read_provenance
from m2td3.training.interrupt import StepBoundary
from m2td3.workflows.show import show_lines

SMALL = {"hidden": (8, 8), "start_steps": 50, "batch_size": 16}


@pytest.mark.long
def test_seeds_with_evaluate_every_give_one_complete_curve_each(tmp_path):
    seen: dict[str, list[int]] = {}

    def note(snapshot: m2td3.Snapshot) -> None:
        if snapshot.event == "checkpoint":
            seen.setdefault(snapshot.run_dir.name, []).append(snapshot.step)

    runs = m2td3.train("InvertedPendulum-1", "td3", steps=200, seeds=[0, 1], run_dir=tmp_path,
                       checkpoint_interval=100, log_interval=100, evaluate_every=100,
                       eval_points=2, eval_episodes=1, callbacks=[note], **SMALL)  # fmt: skip
    assert [run.config.seed for run in runs] == [0, 1]
    assert seen == {run.path.name: [100, 200] for run in runs}  # every seed's snapshots
    for run in runs:
        assert run.finished
        assert [r["step"] for r in run.metrics("eval")] == [100, 200]  # no point lost
        curve = json.loads((run.path / "evaluation" / "summary.json").read_text())
        assert [point["step"] for point in curve["checkpoints"]] == [100, 200]


def test_a_stop_from_a_several_seed_callback_is_one_line(tmp_path):
    with pytest.raises(M2TD3Error, match="seeds trained together cannot stop early"):
        m2td3.train("InvertedPendulum-1", "td3", steps=200, seeds=[0, 1], run_dir=tmp_path,
                    checkpoint_interval=100, log_interval=100,
                    callbacks=[lambda s: "stop"], **SMALL)  # fmt: skip


@pytest.mark.long
def test_the_command_line_takes_seeds_with_evaluate_every(tmp_path, capsys, monkeypatch):
    status, _, err = run_cli(
        ["train", "--scenario", "InvertedPendulum-1", "--algorithm", "td3", "--steps", "200",
         "--checkpoint-interval", "100", "--log-interval", "100", "--set", "hidden=8,8",
         "--set", "start_steps=50", "--set", "batch_size=16", "--seeds", "0-1",
         "--evaluate-every", "200", "--eval-points", "2", "--eval-episodes", "1",
         "--run-dir", str(tmp_path), "--no-progress"], capsys, monkeypatch)  # fmt: skip
    assert status == 0, err
    for seed in (0, 1):
        folder = RunFolder(tmp_path / f"InvertedPendulum-1__td3__s{seed}")
        assert [r["step"] for r in read_metrics(folder, "eval")] == [200]


def test_a_finished_run_is_extended_to_a_larger_budget(tmp_path, capsys, monkeypatch):
    run = m2td3.train("InvertedPendulum-1", "td3", steps=200, run_dir=tmp_path / "run",
                      checkpoint_interval=100, log_interval=100, **SMALL)  # fmt: skip
    status, _, err = run_cli(["train", "--resume", str(run.path), "--steps", "4e2",
                              "--no-progress"], capsys, monkeypatch)  # fmt: skip
    assert status == 0, err
    assert "extending" in err and "from 200 to 400 steps" in err
    again = m2td3.load_run(run.path)
    assert again.config.steps == 400 and again.finished
    assert again.checkpoints == [100, 200, 300, 400]
    steps = [r["step"] for r in again.metrics("train")]
    assert steps == [100, 200, 300, 400]  # each step once
    record = read_provenance(run.path)
    assert [s["event"] for s in record["sessions"]] == ["train", "extend"]
    assert record["sessions"][1]["extended_from"] == 200
    assert "2. extend, extended from 200 to 400 steps" in "\n".join(show_lines(run.path))
    status, out, _ = run_cli(["verify", str(run.path)], capsys, monkeypatch)
    assert status == 0 and "match their SHA-256" in out  # the new config's hash recorded
    evaluate = ["evaluate", str(run.path), "--points", "2", "--episodes", "1", "--workers", "1"]
    status, out, err = run_cli([*evaluate, "--no-progress"], capsys, monkeypatch)
    assert status == 0, err  # its config reads as an unedited one
    assert "step 400: R_worst" in out
    assert f"  run folder: {run.path}" in out  # evaluate's lines name the run folder


def test_an_extension_is_refused_where_a_schedule_depends_on_the_budget(tmp_path):
    run = m2td3.train("InvertedPendulum-1", "m2td3", steps=200, run_dir=tmp_path / "run",
                      checkpoint_interval=100, log_interval=100, omega_std_decay_fraction=0.5,
                      **SMALL)  # fmt: skip
    before = (run.path / "config.json").read_bytes()
    with pytest.raises(M2TD3Error, match=r"cannot extend the run from 200 to 400 steps: Σ_ω's"):
        run.resume(steps=400)
    assert (run.path / "config.json").read_bytes() == before


def test_metrics_of_an_unknown_kind_are_refused_naming_the_kinds(tmp_path):
    run = m2td3.train("InvertedPendulum-1", "td3", steps=100, run_dir=tmp_path / "run",
                      checkpoint_interval=100, log_interval=100, **SMALL)  # fmt: skip
    with pytest.raises(M2TD3Error, match=r"'evals' is not one of 'train', 'episode', 'eval'"):
        run.metrics("evals")
    assert run.metrics("eval") == []
    full = run.evaluate(points=2, episodes=1)
    assert full.as_dict()["adaptive"] is None
    adaptive = run.evaluate(points=2, episodes=2, adaptive=True)
    assert adaptive.as_dict()["adaptive"]["delta"] == 0.01
    json.dumps(adaptive.as_dict())  # JSON-ready


@pytest.mark.parametrize("text", ["2.5", "1e-1", "x", "inf"])
def test_steps_that_are_not_whole_numbers_are_one_line(text, capsys, monkeypatch):
    status, _, err = run_cli(["train", "--scenario", "InvertedPendulum-1", "--steps", text],
                             capsys, monkeypatch)  # fmt: skip
    assert status == 2 and "--steps takes a whole number" in err


def test_help_into_a_pipe_is_not_cut_at_80_columns():
    done = subprocess.run([sys.executable, "-m", "m2td3.cli", "train", "--help"],
                          capture_output=True, text=True, timeout=120, check=False)  # fmt: skip
    assert done.returncode == 0
    assert "…" not in done.stdout
    assert "m2td3.register_algorithm" in done.stdout.replace("│", "").replace(" ", "")


def _start_training(args: list[str]) -> subprocess.Popen:
    return subprocess.Popen(
        [sys.executable, "-m", "m2td3.cli", "train", *args, "--no-progress"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        env={**os.environ, "PYTHONUNBUFFERED": "1", "PYTHONFAULTHANDLER": "1"},
    )  # fmt: skip


def _exit_after_ctrl_c(proc: subprocess.Popen) -> str:
    """Its stderr once it has exited; a process still running 120 s after Ctrl-C fails the test
    with the stacks of its threads (SIGABRT makes the fault handler print them)."""
    proc.send_signal(signal.SIGINT)
    try:
        return proc.communicate(timeout=120)[1]
    except subprocess.TimeoutExpired:
        proc.send_signal(signal.SIGABRT)
        pytest.fail(f"still running 120 s after Ctrl-C; its threads:\n{proc.communicate()[1]}")


def test_a_ctrl_c_while_stepping_is_raised_between_two_steps():
    with StepBoundary() as ctrl_c:
        os.kill(os.getpid(), signal.SIGINT)  # noted, not raised inside the step
        time.sleep(0.01)
        with pytest.raises(KeyboardInterrupt):
            ctrl_c.check()  # raised here, between steps
    with pytest.raises(KeyboardInterrupt), StepBoundary():
        os.kill(os.getpid(), signal.SIGINT)  # during the last step: raised on leaving
        time.sleep(0.01)
    with pytest.raises(KeyboardInterrupt), StepBoundary():
        os.kill(os.getpid(), signal.SIGINT)
        time.sleep(0.01)
        os.kill(os.getpid(), signal.SIGINT)  # a second Ctrl-C is Python's own: at once
        time.sleep(0.01)
        pytest.fail("the second Ctrl-C was not raised at once")
    assert signal.getsignal(signal.SIGINT) is signal.default_int_handler  # restored


def test_ctrl_c_says_how_to_resume(tmp_path):
    run_dir = tmp_path / "run"
    proc = _start_training(["--scenario", "InvertedPendulum-1", "--algorithm", "td3", "--steps",
                            "1000000", "--checkpoint-interval", "100", "--log-interval", "100",
                            "--set", "hidden=8,8", "--set", "start_steps=50", "--set",
                            "batch_size=16", "--run-dir", str(run_dir)])  # fmt: skip
    deadline = time.monotonic() + 300
    while not RunFolder(run_dir).policy_steps() and time.monotonic() < deadline:
        time.sleep(0.5)
    err = _exit_after_ctrl_c(proc)
    assert proc.returncode == 130
    assert f"continue it with `m2td3 train --resume {run_dir}`" in err
    assert "Traceback" not in err


def test_ctrl_c_in_the_wait_for_a_busy_evaluation_folder_names_what_is_left(tmp_path):
    """Issue 43, case 17: the steps not evaluated and the command that evaluates them."""
    run_dir = tmp_path / "run"
    proc = _start_training(["--scenario", "InvertedPendulum-1", "--algorithm", "td3",
                            "--steps", "400", "--checkpoint-interval", "200",
                            "--log-interval", "100", "--set", "hidden=8,8", "--set",
                            "start_steps=50", "--set", "batch_size=16", "--run-dir",
                            str(run_dir), "--evaluate-every", "200", "--eval-points", "2",
                            "--eval-episodes", "1"])  # fmt: skip
    deadline = time.monotonic() + 300
    while not (run_dir / "config.json").exists() and time.monotonic() < deadline:
        time.sleep(0.05)
    (run_dir / "evaluation").mkdir(exist_ok=True)  # another evaluation holds the folder
    with lock_held_by_another_process(run_dir / "evaluation" / ".lock"):
        assert not RunFolder(run_dir).policy_steps()  # taken before the first checkpoint
        while not RunFolder(run_dir).finished() and time.monotonic() < deadline:
            time.sleep(0.5)
        time.sleep(1.0)  # in the end-of-training wait
        err = _exit_after_ctrl_c(proc)
    assert proc.returncode == 130
    assert "background evaluation of step 200, 400 of" in err
    assert (f"`m2td3 evaluate {run_dir} --checkpoints 200,400 --points 2 --episodes 1 --seed 0`"
            in err)  # fmt: skip
    assert "--resume" not in err  # the run is finished: nothing to resume
    assert RunFolder(run_dir).finished()


@pytest.mark.parametrize(
    ("args", "hint"),
    [
        (["--scenario", "hopper-2"], "did you mean 'Hopper-2'? (names are case-sensitive)"),
        (["--scenario", "Hoper-2"], "did you mean 'Hopper-2'"),
        (["--scenario", "Hopper-2", "--algorithm", "M2TD3"], "did you mean 'm2td3'?"),
        (["--scenario", "Hopper-2", "--algorithm", "m2tdd3"], "did you mean 'm2td3'"),
    ],
)
def test_a_mistyped_name_gets_a_did_you_mean(args, hint, capsys, monkeypatch):
    status, _, err = run_cli(["train", *args, "--steps", "100"], capsys, monkeypatch)
    assert status == 2 and hint in err and len(err.strip().splitlines()) == 1
