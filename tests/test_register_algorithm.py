"""A user's own off-policy learner in our loop (docs/algorithms.md, "Your own algorithm"):
``m2td3.register_algorithm`` with tests/custom_learner.py's DDPG-DR, trained from Python and
from the command line (``--algorithm MODULE:NAME``), stopped and resumed in a new process (the
learner named again with ``--algorithm``: the config's builder is never imported; bit for bit
the uninterrupted run), evaluated and reported where the learner's module cannot be imported;
the doc's snippets as written; and every refusal in one line."""

from __future__ import annotations

import dataclasses
import os
import re
import subprocess
import sys
from pathlib import Path

import custom_learner  # registers ddpg-dr (tests/ is on sys.path: conftest.py)
import pytest
from helpers import final_state_bytes, run_cli

import m2td3
from m2td3.algorithms import registry
from m2td3.errors import M2TD3Error
from m2td3.run_folder import RunFolder, TrainConfig, read_config, read_json

TESTS = Path(__file__).resolve().parent
DOC = TESTS.parent / "docs" / "algorithms.md"
SCENARIO = "InvertedPendulum-1"
TINY = {"start_steps": 100, "hidden": (16, 16), "batch_size": 32}
RUN = {"steps": 400, "checkpoint_interval": 200, "log_interval": 100}


def stop_at_first_checkpoint(snapshot: m2td3.Snapshot) -> str | None:
    return "stop" if snapshot.event == "checkpoint" else None


def new_process(*args: str, cwd: Path, pythonpath: bool) -> subprocess.CompletedProcess:
    """``m2td3 ARGS`` in a fresh interpreter: nothing registered in it; ``pythonpath``: the
    learner's module importable there."""
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    if pythonpath:
        env["PYTHONPATH"] = str(TESTS)
    return subprocess.run(
        [sys.executable, "-m", "m2td3.cli", *args],
        cwd=cwd, env=env, capture_output=True, text=True, timeout=300,
    )  # fmt: skip


@pytest.fixture(scope="module")
def folders(tmp_path_factory) -> Path:
    return tmp_path_factory.mktemp("custom")


@pytest.fixture(scope="module")
def stopped(folders) -> m2td3.Run:
    """ddpg-dr trained by ``m2td3.train`` and stopped at its first checkpoint."""
    return m2td3.train(
        SCENARIO, "ddpg-dr", run_dir=folders / "stopped", callbacks=[stop_at_first_checkpoint],
        **RUN, **TINY,
    )  # fmt: skip


def test_registered_run_records_its_builder(stopped):
    config = read_config(stopped.path)
    assert config.algorithm == "ddpg-dr" and not stopped.finished
    assert config.algorithm_builder == "custom_learner:make_ddpg_dr"
    saved = read_json(RunFolder(stopped.path).config)
    assert saved["algorithm_builder"] == config.algorithm_builder
    assert stopped.path.name == "stopped" and stopped.checkpoints == [200]
    assert "--algorithm custom_learner:ddpg-dr" in config.command_line()


def test_our_config_json_has_no_builder(tmp_path):
    saved = TrainConfig.create(SCENARIO, "td3").to_json()
    assert "algorithm_builder" not in saved
    assert TrainConfig.from_json(saved).algorithm_builder == ""


@pytest.mark.long
def test_cli_train_resume_in_a_new_process_and_report(stopped, folders, capsys, monkeypatch):
    # The command line reaches the learner as MODULE:NAME; the whole run, never stopped.
    tiny = [f"--set={k}={','.join(map(str, v)) if isinstance(v, tuple) else v}"
            for k, v in TINY.items()]  # fmt: skip
    args = ["train", "--scenario", SCENARIO, "--algorithm", "custom_learner:ddpg-dr",
            "--steps", "400", "--checkpoint-interval", "200", "--log-interval", "100",
            "--no-progress", "--run-dir", str(folders / "cli"), *tiny]  # fmt: skip
    code, out, err = run_cli(args, capsys, monkeypatch)
    assert code == 0, err
    assert "ddpg-dr on InvertedPendulum-1: 400 steps" in out
    assert read_config(folders / "cli") == read_config(stopped.path)

    # Resumed where nothing is registered: the config's builder is never imported from there
    # (a folder's config never decides what code runs), so the user names it again.
    refused = new_process(
        "train", "--resume", str(stopped.path), "--no-progress", cwd=folders, pythonpath=True
    )  # fmt: skip
    assert refused.returncode == 2 and "--algorithm custom_learner:ddpg-dr" in refused.stderr
    assert not RunFolder(stopped.path).finished()
    resumed = new_process(
        "train", "--resume", str(stopped.path), "--algorithm", "custom_learner:ddpg-dr",
        "--no-progress", cwd=folders, pythonpath=True,
    )  # fmt: skip
    assert resumed.returncode == 0, resumed.stderr
    assert RunFolder(stopped.path).finished()
    assert final_state_bytes(stopped.path) == final_state_bytes(folders / "cli")

    # --resume with --algorithm MODULE:NAME given again is the same algorithm, not a difference
    from m2td3.workflows.train import resume

    notices: list[str] = []
    given = {"algorithm": "custom_learner:ddpg-dr", "scenario": SCENARIO}
    resume(folders / "cli", given=given, notice=notices.append)
    assert notices == [f"{folders / 'cli'} is finished (400 steps): nothing to resume"]
    with pytest.raises(M2TD3Error, match="the config differs in algorithm"):
        resume(folders / "cli", given={"algorithm": "td3"})


def forget_the_learner(monkeypatch) -> None:
    """This process as a new one where the learner's module cannot be imported."""
    monkeypatch.setattr(registry, "REGISTERED", {})
    monkeypatch.delitem(sys.modules, "custom_learner")
    monkeypatch.setattr(sys, "path", [p for p in sys.path if Path(p).resolve() != TESTS])


def test_evaluating_and_reporting_need_the_policy_only(stopped, folders, capsys, monkeypatch):
    forget_the_learner(monkeypatch)
    code, _, err = run_cli(
        ["evaluate", str(stopped.path), "--checkpoints", "all", "--points", "2", "--episodes", "1",
         "--workers", "1", "--no-progress"], capsys, monkeypatch,
    )  # fmt: skip
    assert code == 0, err
    assert RunFolder(stopped.path).evaluated()
    # --include-unfinished: the run is finished only if the resume test ran before this one in
    # the same process (the fixture is shared), which xdist's scheduling does not promise.
    code, _, err = run_cli(
        ["report", str(stopped.path), "--out", str(folders / "report"), "--include-unfinished"],
        capsys, monkeypatch,
    )  # fmt: skip
    assert code == 0, err
    assert "ddpg-dr" in (folders / "report" / "table.md").read_text()
    assert registry.REGISTERED["ddpg-dr"].builder is None  # recorded from the config, not imported


def test_building_the_learner_needs_its_registration(stopped, monkeypatch):
    algorithm, state = m2td3.load_run(stopped.path).learner_state()
    assert algorithm.name == "ddpg-dr" and state.nets.critic.shape[0] == 2
    forget_the_learner(monkeypatch)
    with pytest.raises(M2TD3Error) as error:
        m2td3.load_run(stopped.path).learner_state()
    message = str(error.value)
    assert "\n" not in message and "custom_learner:make_ddpg_dr" in message
    assert "not registered in this process" in message and "import custom_learner" in message


# -- the doc ------------------------------------------------------------------------------------
def doc_blocks() -> dict[str, str]:
    """The section's fenced blocks: the module (its first line names its file), then Python."""
    section = DOC.read_text().partition("## Your own algorithm")[2].partition("\n## ")[0]
    return dict(re.findall(r"^```python\n# (\S+\.py|use)\n(.*?)^```", section, re.S | re.M))


def test_doc_snippets_run_as_written(tmp_path, monkeypatch, capsys):
    blocks = doc_blocks()
    assert set(blocks) == {"my_learners.py", "use"}, blocks.keys()
    (tmp_path / "my_learners.py").write_text(blocks["my_learners.py"])
    monkeypatch.setattr(registry, "REGISTERED", {})  # the doc's ddpg-dr is not the test's
    monkeypatch.chdir(tmp_path)
    monkeypatch.syspath_prepend(str(tmp_path))
    exec(compile(blocks["use"], f"{DOC}, Your own algorithm", "exec"), {"__name__": "doc"})
    run = m2td3.load_run(next((tmp_path / "runs").iterdir()))
    assert run.config.algorithm_builder == "my_learners:make_ddpg_dr" and run.finished
    assert capsys.readouterr().out.strip()


# -- refusals, each one line ---------------------------------------------------------------------
def make_inside() -> registry.Builder:
    def builder(spec, hp, total_steps):  # a closure: no other process can import it
        return custom_learner.make_ddpg_dr(spec, hp, total_steps)

    return builder


def test_builders_other_processes_cannot_import_are_refused():
    with pytest.raises(M2TD3Error, match="as a lambda"):
        m2td3.register_algorithm("lam", lambda spec, hp, steps: None)
    with pytest.raises(M2TD3Error, match="inside a function"):
        m2td3.register_algorithm("inner", make_inside())
    with pytest.raises(M2TD3Error, match="must be a function defined at the top level"):
        m2td3.register_algorithm("partial", __import__("functools").partial(print))
    with pytest.raises(M2TD3Error, match=r"must take \(spec, hyperparameters, total_steps\)"):
        m2td3.register_algorithm("one-arg", custom_learner.not_a_builder)
    assert "lam" not in registry.algorithm_names()


def test_builder_in_main_is_refused(monkeypatch):
    def main_builder(spec, hp, total_steps):
        return None

    main_builder.__qualname__ = "main_builder"
    monkeypatch.setattr(main_builder, "__module__", "__main__")
    with pytest.raises(M2TD3Error, match=r"in __main__ \(a script or notebook\)"):
        m2td3.register_algorithm("script", main_builder)


def test_names_ours_and_clashes_are_refused():
    with pytest.raises(M2TD3Error, match="'td3' is one of ours"):
        m2td3.register_algorithm("td3", custom_learner.make_ddpg_dr)
    with pytest.raises(M2TD3Error, match="'rarl-trpo' is one of ours"):
        m2td3.register_algorithm("rarl-trpo", custom_learner.make_ddpg_dr)
    for bad in ("a b", "x:y", "two__under", "", "-x"):
        with pytest.raises(M2TD3Error, match="letters, digits"):
            m2td3.register_algorithm(bad, custom_learner.make_ddpg_dr)
    m2td3.register_algorithm("ddpg-dr", custom_learner.make_ddpg_dr)  # again: nothing happens
    with pytest.raises(M2TD3Error, match="is built by custom_learner:make_ddpg_dr in this process"):
        m2td3.register_algorithm("ddpg-dr", custom_learner.make_wrong_policy)


def test_unknown_algorithms_name_what_is_allowed():
    with pytest.raises(M2TD3Error) as error:
        TrainConfig.create(SCENARIO, "ddpg-nope")
    message = str(error.value)
    assert "\n" not in message and "td3, dr, m2td3" in message and "rarl-trpo" in message
    assert "registered: ddpg-dr" in message and "MODULE:NAME" in message
    with pytest.raises(M2TD3Error, match="cannot import module 'no_such_module'"):
        TrainConfig.create(SCENARIO, "no_such_module:x")
    with pytest.raises(M2TD3Error, match="neither registers an algorithm 'nothing'"):
        TrainConfig.create(SCENARIO, "custom_learner:nothing")
    ours = TrainConfig.create(SCENARIO, "td3")
    with pytest.raises(M2TD3Error, match="algorithm td3 is one of ours; algorithm_builder"):
        dataclasses.replace(ours, algorithm_builder="custom_learner:make_ddpg_dr").validate()
    with pytest.raises(M2TD3Error, match="unknown algorithm 'unregistered'"):
        dataclasses.replace(ours, algorithm="unregistered").validate()
    with pytest.raises(M2TD3Error, match="algorithm_builder must be module:qualname"):
        dataclasses.replace(ours, algorithm="x", algorithm_builder="custom_learner").validate()


def test_a_policy_evaluation_cannot_load_is_refused(tmp_path, monkeypatch):
    monkeypatch.setattr(registry, "REGISTERED", dict(registry.REGISTERED))
    m2td3.register_algorithm("wrong-policy", custom_learner.make_wrong_policy)
    with pytest.raises(M2TD3Error, match=r"not those of m2td3\.algorithms\.networks\.Actor"):
        m2td3.train(SCENARIO, "wrong-policy", steps=200, run_dir=tmp_path / "w", **TINY)
    assert not (tmp_path / "w").exists()  # refused before any folder: nothing left behind


def test_train_help_lists_every_algorithm(capsys, monkeypatch):
    code, out, _ = run_cli(["train", "--help"], capsys, monkeypatch)
    assert code == 0
    text = " ".join(out.split())
    for name in [*registry.ALGORITHMS, *registry.ON_POLICY, "MODULE:NAME"]:
        assert name in text, name
