"""One product from both doors (docs/architecture.md): the checks the command line makes are
made for Python callers too, because both call the same workflow (``m2td3.workflows``)."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest
from helpers import run_cli

import m2td3
from m2td3.errors import M2TD3Error
from m2td3.run_folder import RunFolder, read_config, read_metrics

IP = "InvertedPendulum-1"
TINY = {"start_steps": 100, "hidden": (16, 16), "batch_size": 32, "buffer_size": 2000}


def zero_policy(obs: np.ndarray) -> np.ndarray:
    return np.zeros((len(obs), 1), np.float32)


def test_an_api_run_that_cannot_fit_gets_the_clis_refusal_before_any_folder(
    tmp_path, capsys, monkeypatch
):
    monkeypatch.chdir(tmp_path)
    monkeypatch.setattr("m2td3.run_folder.config.machine_memory", lambda: 64 * 2**30)
    with pytest.raises(M2TD3Error) as from_python:
        m2td3.train(IP, steps=2_000_000_000, buffer_size=2_000_000_000, run_dir="r")
    assert not Path("r").exists() and not Path("runs").exists()
    args = ["train", "--scenario", IP, "--steps", "2000000000", "--set",
            "buffer_size=2000000000", "--run-dir", "r", "--no-progress"]  # fmt: skip
    code, _, err = run_cli(args, capsys, monkeypatch)
    assert code == 2 and err == f"error: {from_python.value}\n"
    assert "GiB of memory (replay buffer" in str(from_python.value)
    assert not Path("r").exists()


def test_an_api_run_that_diverges_names_its_step_and_last_checkpoint(tmp_path):
    with pytest.raises(M2TD3Error) as error:
        m2td3.train(
            IP, steps=600, checkpoint_interval=200, run_dir=tmp_path / "run", lr_actor=1e300,
            **TINY,
        )  # fmt: skip
    message = str(error.value)
    assert "\n" not in message
    assert message.startswith("the run diverged after step") and "omega must be finite" in message
    assert "stopped (no checkpoint was written)" in message


def test_seeds_train_together_from_python_one_folder_each(tmp_path):
    runs = m2td3.train(IP, "td3", steps=300, seeds=[0, 1], run_dir=tmp_path, **TINY)
    assert [read_config(run.folder).seed for run in runs] == [0, 1]
    assert all(run.finished and run.path.parent == tmp_path for run in runs)
    assert runs[0].path.name != runs[1].path.name
    with pytest.raises(M2TD3Error, match="seed or seeds, not both"):
        m2td3.train(IP, "td3", steps=300, seed=3, seeds=[0, 1], run_dir=tmp_path / "x")
    with pytest.raises(M2TD3Error, match="seeds takes distinct integers"):
        m2td3.train(IP, "td3", steps=300, seeds=[0, -1], run_dir=tmp_path / "y")
    assert not (tmp_path / "x").exists() and not (tmp_path / "y").exists()


@pytest.mark.long
def test_evaluate_every_works_from_python(tmp_path):
    run = m2td3.train(
        IP, "td3", steps=400, checkpoint_interval=200, run_dir=tmp_path / "run",
        evaluate_every=200, eval_points=2, eval_episodes=1, **TINY,
    )  # fmt: skip
    assert [r["step"] for r in run.metrics("eval")] == [200, 400]
    assert [r["step"] for r in read_metrics(RunFolder(run.path), "eval")] == [200, 400]


def test_evaluation_settings_of_the_background_are_checked_before_training(tmp_path):
    for settings, message in (
        ({"evaluate_every": 300}, "not a multiple of the checkpoint interval"),
        ({"evaluate_every": 200, "eval_episodes": 0}, "episodes must be an integer >= 1"),
    ):
        with pytest.raises(M2TD3Error, match=message):
            m2td3.train(
                IP, "td3", steps=400, checkpoint_interval=200, run_dir=tmp_path / "r",
                **settings, **TINY,
            )  # fmt: skip
        assert not (tmp_path / "r").exists()


def test_api_evaluate_caps_workers_at_the_cores_like_the_cli(monkeypatch, capsys):
    import m2td3.workflows.external as external

    monkeypatch.setattr("os.sched_getaffinity", lambda pid: {0, 1})
    used: list[int | None] = []
    real = external.evaluate_request

    def recording(act, scenario, request, progress):
        used.append(request.workers)
        return real(act, scenario, dataclasses.replace(request, workers=1), progress)

    monkeypatch.setattr(external, "evaluate_request", recording)
    m2td3.evaluate(zero_policy, IP, points=2, episodes=1, workers=40)
    assert used == [2]
    assert "--workers 40 is more than the 2 cores available: using 2" in capsys.readouterr().err
    m2td3.evaluate(zero_policy, IP, points=2, episodes=1, workers=40, oversubscribe=True)
    assert used == [2, 40]


def test_api_evaluate_has_the_clis_cost_gate():
    # the API's words for the CLI's --yes (issue 39 item 6)
    with pytest.raises(M2TD3Error, match="give yes=True to start it"):
        m2td3.evaluate(zero_policy, "Hopper-2", points=3000, episodes=30)


@pytest.mark.long
def test_a_checkpoint_whose_background_evaluation_was_interrupted_is_evaluated_on_resume(
    tmp_path, capsys
):
    """Ctrl-C while step 200 is being evaluated, then resume with evaluate_every: step 200 is
    evaluated (issue 34, case 5), and a line says so."""
    from m2td3.workflows.train import resume

    def interrupt(snapshot):  # Ctrl-C at step 300, after a state saved past step 200
        if snapshot.event == "log" and snapshot.step == 300:
            raise KeyboardInterrupt

    folder = tmp_path / "run"
    with pytest.raises(KeyboardInterrupt):
        m2td3.train(
            IP, "td3", steps=400, checkpoint_interval=200, state_interval=100, log_interval=100,
            run_dir=folder, evaluate_every=200, eval_points=2, eval_episodes=1,
            callbacks=[interrupt], **TINY,
        )  # fmt: skip
    # the evaluation of step 200 (a process that takes seconds to start) was still running
    assert read_metrics(RunFolder(folder), "eval") == []
    assert 200 <= read_metrics(RunFolder(folder), "train")[-1]["step"] < 400
    resume(folder, evaluate_every=200, eval_points=2, eval_episodes=1)
    assert [r["step"] for r in read_metrics(RunFolder(folder), "eval")] == [200, 400]
    assert "evaluating step 200 in the background: not evaluated before" in capsys.readouterr().err


# -- issue 34: the API validates with the CLI's one-line errors; options that do not apply ----
@pytest.fixture(scope="module")
def small_run(tmp_path_factory) -> m2td3.Run:
    folder = tmp_path_factory.mktemp("probe") / "run"
    return m2td3.train(IP, "td3", steps=400, checkpoint_interval=200, run_dir=folder, **TINY)


@pytest.mark.parametrize("workers", ["2", float("nan"), 1.5, True])
def test_workers_of_the_wrong_type_are_one_line(workers, small_run):
    """Case 17: ``m2td3.evaluate(..., workers="2")``, ``workers=nan``, ``Run.evaluate(workers=
    "1")`` were raw TypeErrors."""
    with pytest.raises(M2TD3Error, match="workers must be an integer >= 1"):
        m2td3.evaluate(zero_policy, IP, points=2, episodes=1, workers=workers)
    with pytest.raises(M2TD3Error, match="workers must be an integer >= 1"):
        small_run.evaluate(points=2, episodes=1, workers=workers)


@pytest.mark.parametrize("checkpoints", [[200, "400"], [], [True], "final", 2.5, [-200]])
def test_checkpoints_that_are_not_steps_are_named_as_such(checkpoints, small_run):
    """Case 25: ``checkpoints=[200, "400"]`` said "has no checkpoint at step 400", ``[]``
    "at step ;"."""
    with pytest.raises(M2TD3Error, match="checkpoints takes last, all, a step or a non-empty"):
        small_run.evaluate(points=2, episodes=1, checkpoints=checkpoints)


@pytest.mark.parametrize(
    "extra",
    [["--out", "X"], ["--scenario", "Hopper-2"], ["--label", "mine"], ["--overwrite"],
     ["--clip-actions"], ["--train-seed", "3"]],
)  # fmt: skip
def test_options_that_do_not_apply_to_run_folders_are_refused(extra, small_run, capsys,
                                                               monkeypatch, tmp_path):  # fmt: skip
    """Cases 27-28: ``evaluate RUN --out X`` wrote into RUN and said nothing; ``--scenario
    Hopper-2 --label mine`` evaluated the run's own scenario."""
    monkeypatch.chdir(tmp_path)
    args = ["evaluate", str(small_run.path), "--points", "2", "--episodes", "1", *extra]
    code, out, err = run_cli(args, capsys, monkeypatch)
    assert code == 2 and err.count("\n") == 1 and f"{extra[0]}: for --policy only" in err, err
    assert not Path("X").exists() and out == ""


def test_the_background_evaluation_settings_are_checked_before_training(tmp_path, capsys,
                                                                         monkeypatch):  # fmt: skip
    """Case 23: ``--eval-points 1`` failed only after training, in the background."""
    args = ["train", "--scenario", IP, "--steps", "200", "--evaluate-every", "200",
            "--eval-points", "1", "--run-dir", str(tmp_path / "r"), "--no-progress"]  # fmt: skip
    code, _, err = run_cli(args, capsys, monkeypatch)
    assert code == 2 and "--points must be an integer >= 2, got 1" in err, err
    assert not (tmp_path / "r").exists()


def test_the_demo_checks_its_episodes_before_training(tmp_path, capsys, monkeypatch):
    """Case 24: ``m2td3 demo --episodes 0`` wrote config.json before the refusal."""
    code, _, err = run_cli(["demo", "--episodes", "0", "--run-dir", str(tmp_path / "d")],
                           capsys, monkeypatch)  # fmt: skip
    assert code == 2 and "--episodes must be an integer >= 1, got 0" in err
    assert not (tmp_path / "d").exists()


def test_an_ascii_terminal_gets_omega_spelled_out(small_run, tmp_path):
    """Case 22: ``PYTHONIOENCODING=ascii m2td3 evaluate RUN …`` raised UnicodeEncodeError on
    "ω" after the results were written."""
    import os
    import subprocess
    import sys

    env = {**os.environ, "PYTHONIOENCODING": "ascii", "OMP_NUM_THREADS": "1"}
    args = [sys.executable, "-m", "m2td3.cli", "evaluate", str(small_run.path), "--points", "2",
            "--episodes", "1", "--workers", "1", "--no-progress"]  # fmt: skip
    done = subprocess.run(args, env=env, capture_output=True, check=False)
    assert done.returncode == 0, done.stderr.decode(errors="replace")
    assert b"at omega = [" in done.stdout and b"Traceback" not in done.stderr


def test_the_cli_is_a_thin_door():
    """The jobs live in the workflows; the command line only parses, calls and prints."""
    import m2td3.cli

    assert len(Path(m2td3.cli.__file__).read_text().splitlines()) <= 400


def test_the_train_checks_below_the_door_name_each_doors_words(tmp_path, capsys, monkeypatch):
    """train's resume-vs-new checks live in workflows.train.train_as_asked: the command line's
    refusal names its flags, the same refusal raised to Python names the settings."""
    from m2td3.errors import NamesOptions, api_word
    from m2td3.workflows.settings import TrainSettings
    from m2td3.workflows.train import train_as_asked

    run, other = tmp_path / "run", tmp_path / "other"
    args = ["train", "--resume", str(run), "--run-dir", str(other), "--seeds", "0-1"]
    code, _, err = run_cli(args, capsys, monkeypatch)
    assert code == 2 and err == (
        f"error: --resume continues the run in its own folder {run}; --run-dir, --seeds is not "
        "used with it (leave it out, or start a new run without --resume)\n"
    )
    with pytest.raises(NamesOptions) as refused:
        train_as_asked(TrainSettings(seeds="0-1"), resume_dir=run, run_dir=other)
    assert refused.value.worded(api_word).startswith(
        f"resume continues the run in its own folder {run}; run_dir, seeds is not used"
    )
    code, _, err = run_cli(["train", "--scenario", IP, "--seed", "1", "--seeds", "0-1"],
                           capsys, monkeypatch)  # fmt: skip
    assert code == 2 and err == "error: give --seed or --seeds, not both\n"
    assert not run.exists() and not other.exists()


def test_the_evaluate_checks_below_the_door_name_each_doors_words():
    """evaluate's option checks live in workflows.evaluate and workflows.external, worded by the
    door: flags on the command line (tests/test_evaluation_request.py, test_external_policy.py),
    the settings' names in Python."""
    from m2td3.errors import NamesOptions, flag_word
    from m2td3.workflows.evaluate import adaptive_setting, run_folders_given
    from m2td3.workflows.external import spec_request

    assert adaptive_setting(True) is True and adaptive_setting(True, 0.05) == 0.05
    assert adaptive_setting(True, 0.05, full_average=True) is False
    with pytest.raises(M2TD3Error, match=r"^delta, full_average: with adaptive=True only"):
        adaptive_setting(False, 0.05, full_average=True)
    with pytest.raises(NamesOptions, match=r"^out, overwrite=True: for policy only") as refused:
        run_folders_given(["runs"], out="x", overwrite=True, label=None)
    assert refused.value.worded(flag_word).startswith("--out, --overwrite: for --policy only")
    assert run_folders_given(["runs"], out=None) == ["runs"]
    with pytest.raises(M2TD3Error, match="give run folders to evaluate, or policy MODULE:ATTR"):
        run_folders_given([])
    with pytest.raises(M2TD3Error, match="policy evaluates one policy on native: give scenario"):
        spec_request([], IP, "mjx", None, points=2, episodes=1)
    named, request = spec_request(None, IP, "native", "100,200", points=2, episodes=1)
    assert named == IP and request.checkpoints == [100, 200]
    assert request.protocol.points_per_dim == 2 and request.protocol.episodes == 1


def test_api_arguments_of_the_wrong_type_are_one_line(small_run, tmp_path):
    """Case 16: ``callbacks=fn``, ``hidden=32`` and ``policy("final")`` were raw errors."""
    with pytest.raises(M2TD3Error, match="callbacks takes a list of functions"):
        m2td3.train(IP, steps=300, run_dir=tmp_path / "a", callbacks=print)  # type: ignore[arg-type]
    with pytest.raises(M2TD3Error, match=r"hidden must be layer widths >= 1 .* got 32"):
        m2td3.train(IP, steps=300, run_dir=tmp_path / "b", hidden=32)
    assert not (tmp_path / "a").exists() and not (tmp_path / "b").exists()
    for bad in ("final", 2.5, True):
        with pytest.raises(M2TD3Error, match="checkpoint takes last or a step"):
            small_run.policy(bad)  # type: ignore[arg-type]
    assert small_run.policy(400).step == 400


def test_resuming_a_finished_run_says_it_is_finished(small_run, capsys):
    """Issue 31, item 7: ``train --resume`` on a finished run said nothing."""
    from m2td3.workflows.train import resume

    result = resume(small_run.path)
    assert result.steps == 400
    assert "is finished (400 steps): nothing to resume" in capsys.readouterr().err


def test_a_short_demo_spends_a_tenth_of_its_steps_in_warm_up(tmp_path, monkeypatch):
    """Issue 31, item 7: ``m2td3 demo --steps N`` spent the whole run in its warm-up."""
    import m2td3.workflows.demo as demo

    seen = {}

    def stop_before_training(config, run_dir, progress):
        seen["config"] = config
        raise M2TD3Error("stop here")

    monkeypatch.setattr(demo, "train", stop_before_training)
    with pytest.raises(M2TD3Error, match="stop here"):
        demo.demo(steps=1000, run_dir=tmp_path / "d")
    assert seen["config"].hyperparameters.start_steps == 100


def test_version_and_short_help(capsys, monkeypatch):
    """Issue 31, item 7: ``m2td3 --version`` and ``-h``."""
    code, out, _ = run_cli(["--version"], capsys, monkeypatch)
    assert code == 0 and out.strip() == f"m2td3 {m2td3.__version__}"
    code, out, _ = run_cli(["train", "-h"], capsys, monkeypatch)
    assert code == 0 and "--scenario" in out and "--evaluate-every" in out


def test_a_users_file_inside_a_demos_subfolders_is_never_deleted(tmp_path):
    """Issue 34, case 2: ``m2td3 demo --run-dir D`` on a finished demo deleted
    ``D/report/notes.md`` and ``D/evaluation/mine/analysis.txt``."""
    from m2td3.run_folder import write_json
    from m2td3.workflows.demo import _write_marker, clear_demo_folder

    folder = tmp_path / "D"
    run = RunFolder(folder)
    write_json(run.config, {"version": 1})
    write_json(run.summary, {"steps": 10, "episodes": 1})
    (folder / "report").mkdir(parents=True)
    (folder / "report" / "table.md").write_text("| the demo's |")
    (folder / "evaluation").mkdir()
    _write_marker(folder)  # what the demo wrote
    (folder / "report" / "notes.md").write_text("mine")
    (folder / "evaluation" / "mine").mkdir()
    (folder / "evaluation" / "mine" / "analysis.txt").write_text("mine too")
    with pytest.raises(M2TD3Error, match=r"evaluation/mine/analysis\.txt, report/notes\.md"):
        clear_demo_folder(folder)
    assert (folder / "report" / "notes.md").read_text() == "mine"
    (folder / "report" / "notes.md").unlink()
    (folder / "evaluation" / "mine" / "analysis.txt").unlink()
    (folder / "evaluation" / "mine").rmdir()
    clear_demo_folder(folder)  # only the demo's own files: replaced
    assert not folder.exists()
