"""Nothing a user ran is deleted or overwritten, and every number says what produced it
(issue 22). Each failure is injected deterministically: monkeypatched writes, edited files,
named crash points; never a race."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from helpers import run_cli

from m2td3.errors import M2TD3Error, NonFinite
from m2td3.run_folder import RunFolder, write_json
from m2td3.run_folder.request import EvaluationRequest
from m2td3.workflows.demo import clear_demo_folder

POLICY = """
import numpy as np

def act(obs):
    return np.full((len(obs), 1), {value})
"""


# -- demo: never deletes what it did not make --------------------------------------------------
def _finished_demo_folder(path: Path) -> RunFolder:
    run = RunFolder(path)
    write_json(run.config, {"version": 1})
    write_json(run.summary, {"steps": 10, "episodes": 1})
    (run.checkpoints).mkdir(parents=True)
    files = ["config.json", "summary.json"]  # what this demo wrote (a marker lists them)
    marker = {"created_by": "m2td3 demo", "run_dir": str(path.resolve()), "files": files}
    write_json(run.demo_marker, marker)
    return run


def test_demo_refuses_a_folder_holding_a_users_files_and_other_runs(tmp_path, capsys, monkeypatch):
    runs = tmp_path / "runs"
    other = runs / "Hopper-1__m2td3__s0"
    other.mkdir(parents=True)
    (other / "config.json").write_text("{}")
    (runs / "notes.txt").write_text("my notes")

    def no_training(*args, **kwargs):
        raise M2TD3Error("training started")

    monkeypatch.setattr("m2td3.training.loop.train", no_training)
    code, _, err = run_cli(["demo", "--run-dir", str(runs)], capsys, monkeypatch)
    assert code == 2 and "refusing to replace" in err and err.count("\n") == 1, err
    assert (runs / "notes.txt").read_text() == "my notes" and (other / "config.json").exists()


def test_demo_replaces_only_a_finished_demo_run_of_its_own(tmp_path):
    clear_demo_folder(tmp_path / "new")  # a new folder: nothing to do
    (tmp_path / "empty").mkdir()
    clear_demo_folder(tmp_path / "empty")
    own = _finished_demo_folder(tmp_path / "own")
    clear_demo_folder(own.root)
    assert not own.root.exists()
    notes = _finished_demo_folder(tmp_path / "notes")
    (notes.root / "notes.txt").write_text("keep")
    with pytest.raises(M2TD3Error, match=r"files the demo did not write \(notes.txt\)"):
        clear_demo_folder(notes.root)
    unfinished = _finished_demo_folder(tmp_path / "unfinished")
    unfinished.summary.unlink()
    with pytest.raises(M2TD3Error, match="did not finish"):
        clear_demo_folder(unfinished.root)
    moved = _finished_demo_folder(tmp_path / "a")
    moved.root.rename(tmp_path / "b")
    with pytest.raises(M2TD3Error, match="made in another folder"):
        clear_demo_folder(tmp_path / "b")
    assert (notes.root / "notes.txt").exists() and (tmp_path / "b").exists()


# -- external policies: one default folder per policy, never another's overwritten -------------
def _external(spec, capsys, monkeypatch, *extra):
    args = ["evaluate", "--policy", spec, "--scenario", "InvertedPendulum-1", "--points", "2",
            "--episodes", "1", "--workers", "1", "--no-progress", *extra]  # fmt: skip
    return run_cli(args, capsys, monkeypatch)


def test_two_policies_with_one_attribute_name_get_two_folders(tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    Path("a1.py").write_text(POLICY.format(value=0.0))
    Path("a2.py").write_text(POLICY.format(value=0.5))
    code, _, err = _external("a1.py:act", capsys, monkeypatch)
    assert code == 0, err
    code, _, err = _external("a2.py:act", capsys, monkeypatch)
    assert code == 0, err
    folders = sorted(Path("runs/external").iterdir())
    assert len(folders) == 2, folders
    policies = {json.loads((f / "external.json").read_text())["policy"] for f in folders}
    assert policies == {"a1.py:act", "a2.py:act"}


def test_an_output_of_another_policy_is_not_overwritten_without_overwrite(
    tmp_path, capsys, monkeypatch
):
    monkeypatch.chdir(tmp_path)
    Path("a1.py").write_text(POLICY.format(value=0.0))
    Path("a2.py").write_text(POLICY.format(value=0.5))
    assert _external("a1.py:act", capsys, monkeypatch, "--out", "o")[0] == 0
    before = Path("o/evaluation/summary.json").read_bytes()
    code, _, err = _external("a2.py:act", capsys, monkeypatch, "--out", "o")
    assert code == 2 and "holds the results of another policy" in err and "--overwrite" in err
    assert Path("o/evaluation/summary.json").read_bytes() == before
    code, _, err = _external("a1.py:act", capsys, monkeypatch, "--out", "o")  # the same policy
    assert code == 0, err
    code, _, err = _external("a2.py:act", capsys, monkeypatch, "--out", "o", "--overwrite")
    assert code == 0, err
    assert json.loads(Path("o/external.json").read_text())["policy"] == "a2.py:act"
    Path("notes").mkdir()
    Path("notes/todo.txt").write_text("keep")
    code, _, err = _external("a1.py:act", capsys, monkeypatch, "--out", "notes")
    assert code == 2 and "not empty" in err and Path("notes/todo.txt").exists()


EXITING = """
import sys
import numpy as np

def exits(obs):
    sys.exit(0)

def make_broken():
    raise ValueError("not a TD3 model zip")

def make_reader():
    open("/nonexistent/model.zip", "rb")

def huge(obs):
    return np.full((len(obs), 1), 1e9)
"""


@pytest.mark.parametrize(
    ("attr", "message"),
    [
        ("exits", "failed on an observation batch: called sys.exit(0)"),
        ("make_broken", "the factory {file}:make_broken failed: ValueError('not a TD3 model zip')"),
        (
            "make_reader",
            "the factory {file}:make_reader failed: cannot read /nonexistent/model.zip: No such",
        ),
        ("huge", "outside the action space [-3, 3]"),
    ],
)
def test_user_code_that_exits_raises_or_acts_out_of_range_is_one_line(
    attr, message, tmp_path, capsys, monkeypatch
):
    path = tmp_path / "user.py"
    path.write_text(EXITING)
    spec = f"{path}:{attr}"
    code, _, err = _external(spec, capsys, monkeypatch, "--out", str(tmp_path / "o"))
    assert code == 2 and err.count("\n") == 1 and message.format(file=path) in err, err


def test_clip_actions_clips_into_the_action_space(tmp_path, capsys, monkeypatch):
    from m2td3.evaluation.external import load_external_policy

    path = tmp_path / "user.py"
    path.write_text(EXITING)
    act, _ = load_external_policy(f"{path}:huge", "InvertedPendulum-1", clip_actions=True)
    assert np.all(act(np.zeros((2, 4), np.float32)) == 3.0)


# -- tiny real runs ----------------------------------------------------------------------------
TINY = {"start_steps": 100, "hidden": (16, 16), "buffer_size": 2000, "batch_size": 32}


def tiny(steps=400, seed=1, **overrides):
    from m2td3.run_folder import TrainConfig

    return TrainConfig.create(
        "InvertedPendulum-1", "m2td3", seed=seed, steps=steps, checkpoint_interval=200,
        state_interval=150, log_interval=50, overrides={**TINY, **overrides},
    )  # fmt: skip


@pytest.fixture(scope="module")
def finished_run(tmp_path_factory) -> Path:
    from m2td3.training.loop import train

    run_dir = tmp_path_factory.mktemp("finished") / "run"
    train(tiny(), run_dir)
    return run_dir


def _copy(run_dir: Path, to: Path) -> Path:
    import shutil

    shutil.copytree(run_dir, to)
    return to


# -- the report's "last" is the run's last checkpoint; unfinished runs are labelled -----------
@pytest.mark.long
def test_the_report_shows_the_runs_last_checkpoint_whatever_was_evaluated_last(
    finished_run, tmp_path
):
    from m2td3.evaluation.runs import evaluate_run
    from m2td3.reporting.report import write_report

    run_dir = _copy(finished_run, tmp_path / "run")
    full = evaluate_run(
        run_dir, EvaluationRequest.build(checkpoints="all", points=2, episodes=1, workers=1)
    )
    by_step = {c.step: c for c in full.checkpoints}
    assert by_step[200].worst != by_step[400].worst  # otherwise the test shows nothing
    latest = evaluate_run(
        run_dir, EvaluationRequest.build(checkpoints=[200], points=2, episodes=1, workers=1)
    )
    assert latest.last.step == 200  # the latest call's last step, not the run's
    [row] = write_report([run_dir], tmp_path / "report")["rows"]
    assert row["worst"] == by_step[400].worst
    evaluate_run(
        _copy(finished_run, tmp_path / "only200"),
        EvaluationRequest.build(checkpoints=[200], points=2, episodes=1, workers=1),
    )
    with pytest.raises(M2TD3Error, match=r"its last checkpoint \(step 400\) is not evaluated"):
        write_report([tmp_path / "only200"], tmp_path / "r2")


@pytest.mark.long
def test_an_unfinished_run_is_left_out_or_labelled_with_the_step_it_reached(finished_run, tmp_path):
    from m2td3.evaluation.runs import evaluate_run
    from m2td3.reporting.report import write_report
    from m2td3.training.loop import train

    done = _copy(finished_run, tmp_path / "done")
    evaluate_run(done, EvaluationRequest.build(checkpoints="last", points=2, episodes=1, workers=1))
    killed = tmp_path / "killed"
    train(tiny(seed=2), killed, stop_after=200)
    evaluate_run(
        killed, EvaluationRequest.build(checkpoints="last", points=2, episodes=1, workers=1)
    )
    result = write_report([tmp_path], tmp_path / "report")
    assert [row["seeds"] for row in result["rows"]] == [1]  # never averaged with the finished
    [item] = result["left_out"]
    assert item.run_dir == killed and "unfinished: trained to step 200 of 400" in item.reason
    rows = write_report([tmp_path], tmp_path / "r2", include_unfinished=True)["rows"]
    labels = sorted(row["algorithm"] for row in rows)
    assert len(rows) == 2 and any("unfinished at step 200 of 400" in label for label in labels)


# -- the grid cache: arrays and their key are one file ----------------------------------------
def test_a_failed_key_write_never_pairs_new_arrays_with_an_old_key(
    finished_run, tmp_path, monkeypatch
):
    import m2td3.run_folder.grid as grid_module
    from m2td3.evaluation.runs import evaluate_run

    run_dir = _copy(finished_run, tmp_path / "run")
    five = evaluate_run(
        run_dir, EvaluationRequest.build(checkpoints="last", points=5, episodes=1, workers=1)
    ).last
    three = evaluate_run(
        _copy(finished_run, tmp_path / "ref3"),
        EvaluationRequest.build(checkpoints="last", points=3, episodes=1, workers=1),
    ).last
    assert five.worst_omega != three.worst_omega  # otherwise the test shows nothing
    real_write_json = grid_module.write_json

    def fail_on_grid_json(path, obj):
        if Path(path).name.startswith("grid_"):
            raise M2TD3Error(f"cannot write {path}: No space left on device")
        real_write_json(path, obj)

    monkeypatch.setattr(grid_module, "write_json", fail_on_grid_json)
    with pytest.raises(M2TD3Error, match="No space left"):
        evaluate_run(
            run_dir, EvaluationRequest.build(checkpoints="last", points=3, episodes=1, workers=1)
        )  # new arrays written, the .json not
    monkeypatch.setattr(grid_module, "write_json", real_write_json)
    notices: list[str] = []
    again = evaluate_run(
        run_dir,
        EvaluationRequest.build(checkpoints="last", points=5, episodes=1, workers=1),
        notice=notices.append,
    ).last
    assert again.worst_omega == five.worst_omega and again.worst == five.worst
    three_again = evaluate_run(
        run_dir, EvaluationRequest.build(checkpoints="last", points=3, episodes=1, workers=1)
    ).last
    assert three_again.worst_omega == three.worst_omega


# -- checkpoints the manifest does not know, and the config's hash -----------------------------
def test_a_checkpoint_the_manifest_does_not_list_or_beyond_the_steps_is_refused(
    finished_run, tmp_path
):
    from m2td3.evaluation.runs import evaluate_run
    from m2td3.run_folder import load_policy

    run_dir = _copy(finished_run, tmp_path / "run")
    run = RunFolder(run_dir)
    run.policy(300).write_bytes(run.policy(200).read_bytes())  # cp policy_…200 policy_…300
    with pytest.raises(M2TD3Error, match=r"policy_000000300.msgpack is not in the run's checksum"):
        load_policy(run_dir, 300)
    run.policy(5000).write_bytes(run.policy(200).read_bytes())
    with pytest.raises(M2TD3Error, match=r"policy_000005000.msgpack is beyond the run's 400 steps"):
        evaluate_run(
            run_dir, EvaluationRequest.build(checkpoints="last", points=2, episodes=1, workers=1)
        )
    manifest = run.manifest()  # even listed, a step beyond the run's steps is not accepted
    digest = manifest[run.key(run.policy(200))]
    write_json(run.manifest_file, {**manifest, run.key(run.policy(5000)): digest})
    with pytest.raises(M2TD3Error, match=r"beyond the run's 400 steps"):
        load_policy(run_dir, 5000)
    assert (
        evaluate_run(
            run_dir, EvaluationRequest.build(checkpoints=[400], points=2, episodes=1, workers=1)
        ).last.step
        == 400
    )


@pytest.mark.parametrize(
    ("field", "value"),
    [("scenario", "InvertedPendulum-2"), ("seed", 7), ("steps", 4000), ("algorithm", "td3")],
)
def test_an_edited_config_is_refused_with_how_to_start_a_new_run(
    field, value, finished_run, tmp_path
):
    from m2td3.evaluation.runs import evaluate_run
    from m2td3.reporting.report import write_report

    run_dir = _copy(finished_run, tmp_path / "run")
    evaluate_run(
        run_dir, EvaluationRequest.build(checkpoints="last", points=2, episodes=1, workers=1)
    )
    run = RunFolder(run_dir)
    data = json.loads(run.config.read_text())
    data[field] = value
    run.config.write_text(json.dumps(data))
    with pytest.raises(M2TD3Error, match=r"was changed after the run started.*m2td3 train"):
        evaluate_run(
            run_dir, EvaluationRequest.build(checkpoints="last", points=2, episodes=1, workers=1)
        )
    with pytest.raises(M2TD3Error, match=r"was changed after the run started"):
        write_report([run_dir], tmp_path / "report")


def test_an_edited_config_of_an_unfinished_run_is_not_resumed(tmp_path, capsys, monkeypatch):
    from m2td3.training.loop import train

    run_dir = tmp_path / "run"
    train(tiny(), run_dir, stop_after=200)
    run = RunFolder(run_dir)
    data = json.loads(run.config.read_text())
    data["hyperparameters"]["start_steps"] = 150
    run.config.write_text(json.dumps(data))
    state = (run.latest_state_dir() / "learner.msgpack").read_bytes()
    code, _, err = run_cli(
        ["train", "--resume", str(run_dir), "--no-progress"], capsys, monkeypatch
    )
    assert code == 2 and err.count("\n") == 1 and "was changed after the run started" in err, err
    assert "--set start_steps=150" in err and not run.finished()
    assert (run.latest_state_dir() / "learner.msgpack").read_bytes() == state


def test_a_folder_without_its_manifest_is_refused_until_rebuilt(
    finished_run, tmp_path, capsys, monkeypatch
):
    from m2td3.evaluation.runs import evaluate_run

    run_dir = _copy(finished_run, tmp_path / "run")
    run = RunFolder(run_dir)
    code, out, err = run_cli(["verify", str(run_dir)], capsys, monkeypatch)
    assert code == 0 and "match their SHA-256" in out, err
    run.manifest_file.unlink()
    with pytest.raises(
        M2TD3Error, match=r"no checksum manifest.*m2td3 verify .* --rebuild-manifest"
    ):
        evaluate_run(
            run_dir, EvaluationRequest.build(checkpoints="last", points=2, episodes=1, workers=1)
        )
    run.policy(9000).write_bytes(run.policy(400).read_bytes())
    code, out, err = run_cli(["verify", str(run_dir), "--rebuild-manifest"], capsys, monkeypatch)
    assert code == 0 and "not checked" in out and "policy_000009000.msgpack (beyond" in out, err
    assert "config.json" in run.manifest() and run.key(run.policy(9000)) not in run.manifest()
    with pytest.raises(M2TD3Error, match="beyond the run's 400 steps"):
        evaluate_run(
            run_dir, EvaluationRequest.build(checkpoints="last", points=2, episodes=1, workers=1)
        )  # "last" is the stray file: refused
    run.policy(9000).unlink()
    assert (
        evaluate_run(
            run_dir, EvaluationRequest.build(checkpoints="last", points=2, episodes=1, workers=1)
        ).last.step
        == 400
    )
    code, _, err = run_cli(["verify", str(run_dir), "--rebuild-manifest"], capsys, monkeypatch)
    assert code == 2 and "already has a checksum manifest" in err
    data = bytearray(run.policy(200).read_bytes())
    data[10] ^= 1
    run.policy(200).write_bytes(bytes(data))
    code, _, err = run_cli(["verify", str(run_dir)], capsys, monkeypatch)
    assert code == 2 and "policy_000000200.msgpack is corrupt" in err and err.count("\n") == 1


# -- train: flags a resume does not use; a diverged run says so -------------------------------
def test_a_resume_refuses_flags_it_does_not_use(finished_run, tmp_path, capsys, monkeypatch):
    run_dir = _copy(finished_run, tmp_path / "run")
    args = ["train", "--resume", str(run_dir), "--run-dir", str(tmp_path / "elsewhere")]
    code, _, err = run_cli([*args, "--no-progress"], capsys, monkeypatch)
    assert code == 2 and "--run-dir is not used" in err and err.count("\n") == 1, err
    assert not (tmp_path / "elsewhere").exists()


@pytest.mark.long
def test_a_diverged_run_says_so_with_its_step_and_the_last_finite_checkpoint(
    tmp_path, capsys, monkeypatch
):
    run_dir = tmp_path / "run"
    args = ["train", "--scenario", "InvertedPendulum-1", "--steps", "600",
            "--checkpoint-interval", "200", "--set", "start_steps=100", "--set", "hidden=16,16",
            "--set", "batch_size=32", "--set", "buffer_size=2000", "--set", "lr_actor=1e300",
            "--run-dir", str(run_dir), "--no-progress"]  # fmt: skip
    code, _, err = run_cli(args, capsys, monkeypatch)
    lines = [line for line in err.splitlines() if line.startswith("error:")]
    assert code == 2 and len(lines) == 1, err
    # ω turns NaN before the first checkpoint is due (it was "omega must be finite, got [nan]")
    assert "the run diverged after step" in lines[0] and "omega must be finite" in lines[0]
    assert "stopped (no checkpoint was written)" in lines[0]


def test_the_divergence_message_names_the_last_finite_checkpoint(finished_run, tmp_path):
    from m2td3.workflows.train import diverged

    run = RunFolder(_copy(finished_run, tmp_path / "run"))
    message = str(diverged(NonFinite("omega must be finite, got [nan]"), run))
    assert message.startswith("the run diverged after step 400 (the last one logged)")
    assert f"the last finite checkpoint is {run.policy(400)}" in message
    other = M2TD3Error("critic_loss is nan at step 7; stopped (no checkpoint was written)")
    assert diverged(other, run) is other  # already says where it stopped
    # known by its type, not its wording: a bad setting that says "finite" is no divergence
    setting = M2TD3Error("hyperparameter lr_actor must be finite, got nan")
    assert diverged(setting, run) is setting


# -- one line for what cannot be held, read, written or run -----------------------------------
@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["train", "--scenario", "InvertedPendulum-1", "--seed", "99999999999999999999"],
         "seed must be <= 4294967295"),
        (["train", "--scenario", "InvertedPendulum-1", "--set", f"n_candidates={10**20}"],
         f"hyperparameter n_candidates={10**20} is too large"),
        (["train", "--scenario", "InvertedPendulum-1", "--steps", "2000000000",
          "--set", "buffer_size=2000000000"], "GiB of memory (replay buffer"),
        (["train", "--scenario", "InvertedPendulum-1", "--set", "hidden=100000,100000"],
         "GiB of memory (replay buffer"),
        (["evaluate", "--policy", "x.py:act", "--scenario", "Hopper-3", "--points", "1000000"],
         "EiB of memory"),
        (["evaluate", "--policy", "x.py:act", "--scenario", "Hopper-2", "--points", "3000"],
         "give --yes to start it"),
        (["evaluate", "--policy", "x.py:act", "--scenario", "Hopper-2", "--seed", "99999999999"],
         "--seed must be <= 4,294,967,295"),
        (["train", "--scenario", "InvertedPendulum-1", "--seeds", "0-99999999999999999999"],
         "seeds must be <= 4294967295"),
    ],
)  # fmt: skip
def test_numbers_beyond_what_the_machine_holds_are_one_line_and_make_no_folder(
    args, message, tmp_path, capsys, monkeypatch
):
    monkeypatch.chdir(tmp_path)
    monkeypatch.setattr("m2td3.run_folder.config.machine_memory", lambda: 64 * 2**30)
    code, _, err = run_cli([*args, "--no-progress"], capsys, monkeypatch)
    assert code == 2 and err.count("\n") == 1 and message in err, err
    assert not Path("runs").exists()


def test_the_cost_of_a_huge_evaluation_is_printed_and_it_needs_yes(capsys, monkeypatch):
    from m2td3.workflows.evaluate import check_cost

    monkeypatch.setattr("m2td3.run_folder.config.machine_memory", lambda: 64 * 2**30)
    # below the doors the API's words; the command line says --yes (the case above)
    with pytest.raises(M2TD3Error, match=r"up to 270,000,030 episodes .*days .*give yes=True"):
        check_cost([], "Hopper-2", EvaluationRequest.build(points=3000, episodes=30), yes=False)
    check_cost([], "Hopper-2", EvaluationRequest.build(points=3000, episodes=30), yes=True)
    assert "note: this evaluation runs up to 270,000,030 episodes" in capsys.readouterr().err
    check_cost([], "Hopper-2", EvaluationRequest.build(), yes=False)  # the paper's: no word
    assert capsys.readouterr().err == ""


def test_more_workers_than_cores_are_capped_unless_forced(capsys, monkeypatch):
    from m2td3.workflows.evaluate import cap_workers

    monkeypatch.setattr("os.sched_getaffinity", lambda pid: {0, 1})
    assert cap_workers(40, oversubscribe=False) == 2
    assert "--workers 40 is more than the 2 cores available: using 2" in capsys.readouterr().err
    assert cap_workers(40, oversubscribe=True) == 40 and cap_workers(None, False) is None


def test_os_errors_say_whether_reading_writing_or_running_failed(tmp_path, capsys, monkeypatch):
    import errno
    import subprocess

    import m2td3.cli as cli

    def read_missing():
        Path("/nonexistent/model.zip").read_bytes()

    def run_missing():
        subprocess.run(["/nonexistent/ffmpeg"], check=False)

    def disk_full():
        raise OSError(errno.ENOSPC, "No space left on device", str(tmp_path / "x"))

    for action, expected in (
        (read_missing, "error: cannot read /nonexistent/model.zip: No such file or directory"),
        (run_missing, "error: cannot run /nonexistent/ffmpeg: No such file or directory"),
        (disk_full, f"error: cannot write {tmp_path / 'x'}: No space left on device"),
    ):
        monkeypatch.setattr(cli, "app", action)
        with pytest.raises(SystemExit):
            cli.main()
        err = capsys.readouterr().err
        assert err.startswith(expected) and err.count("\n") == 1, err


def test_the_memory_estimate_counts_buffer_networks_and_candidates():
    from types import SimpleNamespace

    from m2td3.run_folder import TrainConfig

    spec = SimpleNamespace(obs_dim=4, action_dim=1, omega_dim=1)
    config = TrainConfig.create("InvertedPendulum-1", "m2td3", steps=1000, overrides={
        "hidden": (2, 2), "buffer_size": 500, "batch_size": 10, "n_candidates": 3})  # fmt: skip
    need = config.memory_estimate(spec)
    # rows: min(500, 1000) of 2·4 + 1 + 1 + 2 = 12 float32
    assert need["buffer"] == 500 * 12 * 4 and need["buffer_rows"] == 500
    actor = (4 * 2 + 2) + (2 * 2 + 2) + (2 * 1 + 1)  # 19
    critic = (6 * 2 + 2) + (2 * 2 + 2) + (2 * 1 + 1)  # 23
    parameters = 2 * actor + 2 * critic + 3 * (1 + 2)
    assert need["networks"] == parameters * 6 * 4 + 10 * 4 * 3 * 4
    with pytest.raises(
        M2TD3Error, match=r"needs about .* GiB of memory .*this machine has 0.0 GiB"
    ):
        config.check_memory(spec, available=1000)


@pytest.mark.parametrize(
    ("env", "missing", "message"),
    [
        ({"MUJOCO_GL": "glfw"}, None, "needs a display (DISPLAY is not set)"),
        ({"MUJOCO_GL": "osmesa"}, "OSMesa", "apt-get install libosmesa6"),
        ({"MUJOCO_GL": "egl"}, "EGL", "apt-get install libegl1"),
        ({"IMAGEIO_FFMPEG_EXE": "/nonexistent/ffmpeg"}, None,
         "cannot run ffmpeg: IMAGEIO_FFMPEG_EXE=/nonexistent/ffmpeg is not an executable"),
    ],
)  # fmt: skip
def test_what_rendering_lacks_is_one_line_naming_the_package(
    env, missing, message, tmp_path, capsys, monkeypatch
):
    import ctypes.util

    for name in ("DISPLAY", "WAYLAND_DISPLAY", "MUJOCO_GL", "IMAGEIO_FFMPEG_EXE"):
        monkeypatch.delenv(name, raising=False)
    for name, value in env.items():
        monkeypatch.setenv(name, value)
    real = ctypes.util.find_library
    monkeypatch.setattr(ctypes.util, "find_library", lambda n: None if n == missing else real(n))
    code, _, err = run_cli(["render", str(tmp_path / "run"), "--omega", "5"], capsys, monkeypatch)
    assert code == 2 and err.count("\n") == 1 and message in err, err
