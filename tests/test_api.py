"""The public Python API (docs/api.md): every python block of the doc is run as written (tiny
budgets on InvertedPendulum-1), then unit tests of train / load_run / evaluate / Run and of the
callback wrapper the training loop's hook calls."""

from __future__ import annotations

import dataclasses
import inspect
import re
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import numpy as np
import pytest

import m2td3
from m2td3 import api
from m2td3.errors import M2TD3Error
from m2td3.run_folder import RunFolder, read_config

ROOT = Path(__file__).resolve().parents[1]
DOC = ROOT / "docs" / "api.md"
TINY = {"start_steps": 100, "hidden": (16, 16), "batch_size": 32}


def python_blocks(text: str) -> list[str]:
    """The fenced ```python blocks of a Markdown text, in order."""
    return re.findall(r"^```python\n(.*?)^```", text, flags=re.S | re.M)


BLOCKS = python_blocks(DOC.read_text())


# -- the doc, block by block ---------------------------------------------------------------------
class Notebook:
    """The doc's cells in one namespace and one working folder (per test process, so the blocks
    also run right when pytest-xdist spreads them over workers: each runs what it lacks)."""

    def __init__(self, folder: Path):
        self.folder = folder
        self.namespace: dict[str, Any] = {"__name__": "api_md"}
        self.done = 0

    def run_through(self, index: int, monkeypatch) -> None:
        monkeypatch.chdir(self.folder)
        while self.done <= index:
            code = BLOCKS[self.done]
            exec(compile(code, f"{DOC}, python block {self.done}", "exec"), self.namespace)
            self.done += 1


@pytest.fixture(scope="module")
def notebook(tmp_path_factory) -> Notebook:
    return Notebook(tmp_path_factory.mktemp("api_md"))


def test_the_doc_has_the_snippets_it_promises():
    assert len(BLOCKS) >= 6
    assert any("m2td3.train(" in b for b in BLOCKS)
    assert any("m2td3.evaluate(" in b for b in BLOCKS)
    assert any("callbacks=" in b for b in BLOCKS)
    assert "docs/api.md" in (ROOT / "README.md").read_text()


@pytest.mark.long
@pytest.mark.parametrize("index", range(len(BLOCKS)))
def test_doc_block_runs(notebook, index, monkeypatch, capsys):
    notebook.run_through(index, monkeypatch)
    assert capsys.readouterr().out.strip()  # every cell shows something


def test_doc_results_are_right(notebook, monkeypatch):
    notebook.run_through(len(BLOCKS) - 1, monkeypatch)
    ns = notebook.namespace
    run, result = ns["run"], ns["result"]
    assert run.checkpoints == [200, 400, 600] and run.finished
    assert result.step == 600 and set(result.worst_omega) == {"pole mass"}
    assert result.worst <= result.average and result.grid.returns.shape == (2, 1)
    assert (notebook.folder / "zero_policy_grid.npz").is_file()
    assert ns["same"] == run
    assert sorted(ns["worst_by_step"]) == [200, 400] and ns["early"].finished
    figures = {p.name for p in ns["report"]["figures"]}
    assert "learning_curves_InvertedPendulum-1.png" in figures


# -- train / load_run / Run ----------------------------------------------------------------------
@pytest.fixture(scope="module")
def tiny_run(tmp_path_factory) -> api.Run:
    folder = tmp_path_factory.mktemp("api") / "run"
    return m2td3.train(
        "InvertedPendulum-1",
        "td3",
        steps=300,
        seed=2,
        run_dir=folder,
        checkpoint_interval=150,
        log_interval=100,
        **TINY,
    )


def test_train_writes_an_ordinary_run_folder(tiny_run):
    assert isinstance(tiny_run, api.Run) and tiny_run.path.name == "run"
    config = read_config(tiny_run.path)
    assert config == tiny_run.config and config.algorithm == "td3" and config.seed == 2
    assert config.steps == 300 and config.checkpoint_interval == 150
    assert config.hyperparameters.hidden == (16, 16) and config.hyperparameters.start_steps == 100
    assert tiny_run.checkpoints == [150, 300] and tiny_run.finished
    assert tiny_run.metrics("train") and all(
        r["kind"] == "train" for r in tiny_run.metrics("train")
    )
    assert Path(tiny_run) == tiny_run.path  # os.PathLike


def test_policy_params_and_learner_state_agree(tiny_run):
    from m2td3.algorithms.networks import Actor

    obs = np.linspace(-0.1, 0.1, 4).astype(np.float32)
    act = tiny_run.policy()
    assert act.step == 300 and tiny_run.policy(150).step == 150
    params = tiny_run.params()
    actor = Actor(1, 3.0, (16, 16))
    np.testing.assert_allclose(np.asarray(actor.apply(params, obs[None]))[0], act(obs), rtol=1e-6)
    algorithm, state = tiny_run.learner_state()
    np.testing.assert_allclose(
        np.asarray(algorithm.act(state.nets.actor, obs[None]))[0], act(obs), rtol=1e-6
    )
    early = tiny_run.params(150)
    assert not np.allclose(
        early["params"]["MLP_0"]["dense_0"]["kernel"],
        params["params"]["MLP_0"]["dense_0"]["kernel"],
    )
    with pytest.raises(M2TD3Error, match="no checkpoint at step 7"):
        tiny_run.params(7)


def test_run_evaluate_is_the_cli_evaluation_and_matches_evaluate(tiny_run):
    result = tiny_run.evaluate(points=2, episodes=1, checkpoints="all")
    assert isinstance(result, api.WorstCase) and result.step == 300
    assert RunFolder(tiny_run.path).evaluated()  # what `m2td3 report` reads
    direct = m2td3.evaluate(tiny_run.policy(), "InvertedPendulum-1", points=2, episodes=1)
    assert direct.step is None
    assert (direct.worst, direct.average, direct.reference) == (
        result.worst,
        result.average,
        result.reference,
    )
    assert direct.worst_omega == result.worst_omega
    assert result.as_dict()["worst"] == result.worst
    with pytest.raises(dataclasses.FrozenInstanceError):
        result.worst = 0.0  # type: ignore[misc]


def test_load_run_and_resume_of_a_finished_run_change_nothing(tiny_run):
    loaded = m2td3.load_run(tiny_run.path)
    assert loaded == tiny_run and loaded.config == tiny_run.config
    before = (tiny_run.path / "metrics.jsonl").read_bytes()
    assert loaded.resume() is loaded
    assert (tiny_run.path / "metrics.jsonl").read_bytes() == before


@pytest.mark.long
def test_resume_continues_an_interrupted_run_to_the_uninterrupted_result(tmp_path):
    from helpers import final_state_bytes

    from m2td3.training.loop import train as loop_train

    kw = dict(steps=300, seed=4, checkpoint_interval=150, log_interval=100, state_interval=100)
    full = m2td3.train("InvertedPendulum-1", "td3", run_dir=tmp_path / "full", **kw, **TINY)
    config = full.config
    loop_train(config, tmp_path / "cut", stop_after=220)  # dies mid-run
    cut = m2td3.load_run(tmp_path / "cut")
    assert not cut.finished
    cut.resume()
    assert cut.finished and final_state_bytes(cut.path) == final_state_bytes(full.path)


@pytest.mark.parametrize(
    ("call", "message"),
    [
        (lambda d: m2td3.train("Nope-1", steps=100, run_dir=d), "Nope-1"),
        (lambda d: m2td3.train("InvertedPendulum-1", "zz", steps=100, run_dir=d), "unknown algo"),
        (
            lambda d: m2td3.train("InvertedPendulum-1", steps=300, run_dir=d, learning_rat=1.0),
            "unknown hyperparameter",
        ),
        (lambda d: m2td3.load_run(d / "missing"), "no run folder"),
        (lambda d: m2td3.load_run(d), "holds no run"),
        (lambda d: m2td3.evaluate("not a function", "InvertedPendulum-1"), "must be a function"),
        (
            lambda d: m2td3.evaluate(lambda o: np.zeros((len(o), 3)), "InvertedPendulum-1"),
            "shape",
        ),
        (
            lambda d: m2td3.evaluate(lambda o: o[:, :1], "InvertedPendulum-1", points=0),
            r"^points must be",
        ),
    ],
)
def test_bad_input_is_one_error_line(tmp_path, call, message):
    with pytest.raises(M2TD3Error, match=message):
        call(tmp_path)


def test_run_evaluate_checks_its_arguments_first(tiny_run):
    with pytest.raises(M2TD3Error, match=r"^episodes must be an integer >= 1"):
        tiny_run.evaluate(points=2, episodes=0)
    with pytest.raises(M2TD3Error, match="checkpoints takes last, all"):
        tiny_run.evaluate(points=2, episodes=1, checkpoints="first")  # type: ignore[arg-type]


def test_train_refuses_a_folder_that_holds_a_run(tiny_run):
    with pytest.raises(M2TD3Error, match="already holds a run"):
        m2td3.train("InvertedPendulum-1", "td3", steps=300, run_dir=tiny_run.path, **TINY)


def test_the_package_is_typed_and_the_api_is_at_the_top_level():
    import m2td3 as package

    assert (Path(package.__file__).parent / "py.typed").is_file()
    assert 'm2td3" = ["py.typed"]' in (ROOT / "pyproject.toml").read_text()
    for name in ("train", "load_run", "evaluate", "Run", "WorstCase", "Snapshot"):
        assert name in package.__all__ and getattr(package, name) is getattr(api, name)
    hints = inspect.signature(api.train).parameters
    assert hints["steps"].kind is inspect.Parameter.KEYWORD_ONLY
    assert inspect.signature(api.train).return_annotation in ("Run | list[Run]", api.Run)
    with pytest.raises(AttributeError):
        package.no_such_name  # noqa: B018


def test_import_m2td3_stays_light():
    """The API is imported on first use: ``import m2td3`` (to register the Gymnasium ids) does
    not load JAX."""
    import subprocess
    import sys

    code = (
        "import sys, m2td3; print('jax' in sys.modules); m2td3.train; print('jax' in sys.modules)"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.split() == ["False", "True"]


# -- callbacks ------------------------------------------------------------------------------------
def _info(**kw: Any) -> dict[str, Any]:
    return {
        "event": "log",
        "step": 100,
        "total_steps": 300,
        "run_dir": "runs/x",
        "metrics": {"critic_loss": np.float32(1.5), "candidate_omega": np.ones((2, 1))},
        "episode_returns": [1.0, 2.0],
        "checkpoint": None,
        **kw,
    }


def test_a_snapshot_is_a_read_only_copy():
    source = _info()
    seen = []
    hook = api.as_hook(seen.append)
    assert hook(source) is None
    [snapshot] = seen
    assert snapshot.event == "log" and snapshot.step == 100 and snapshot.run_dir == Path("runs/x")
    assert snapshot.metrics["critic_loss"] == 1.5 and snapshot.episode_returns == (1.0, 2.0)
    with pytest.raises(TypeError):
        snapshot.metrics["critic_loss"] = 0.0  # type: ignore[index]
    with pytest.raises(ValueError, match="read-only"):
        snapshot.metrics["candidate_omega"][0, 0] = 5.0
    assert source["metrics"]["candidate_omega"][0, 0] == 1.0  # a copy, not the loop's array
    with pytest.raises(dataclasses.FrozenInstanceError):
        snapshot.step = 5  # type: ignore[misc]


def test_a_callback_answers_stop_or_none_only():
    assert api.as_hook(lambda s: "stop")(_info()) == "stop"
    with pytest.raises(M2TD3Error, match="returned 'halt'"):
        api.as_hook(lambda s: "halt")(_info())
    with pytest.raises(M2TD3Error, match="must be functions"):
        api.as_hook(42)  # type: ignore[arg-type]
    with pytest.raises(M2TD3Error, match="unknown event"):
        api.as_hook(lambda s: None)(_info(event="episode"))


def test_callbacks_reach_the_loop_as_hooks(tmp_path, monkeypatch):
    """The API side of the hook, against a stand-in loop that calls it at two points."""
    from m2td3.training import loop

    calls: list[tuple[str, int]] = []

    def fake_train(config, run_dir=None, *, resume=False, progress=False, callbacks=(), **_):
        for event, step in (("checkpoint", 150), ("log", 200), ("checkpoint", 300)):
            info = _info(event=event, step=step, run_dir=run_dir)
            info["checkpoint"] = step if event == "checkpoint" else None
            if any([hook(info) == "stop" for hook in callbacks]):
                break
        return SimpleNamespace(run_dir=Path(run_dir))  # the loop's result, as far as read

    monkeypatch.setattr(loop, "train", fake_train)

    def record(snapshot: api.Snapshot) -> str | None:
        calls.append((snapshot.event, snapshot.step))
        return "stop" if snapshot.step >= 200 else None

    run = m2td3.train("InvertedPendulum-1", steps=300, run_dir=tmp_path / "r", callbacks=[record])
    assert calls == [("checkpoint", 150), ("log", 200)] and run.path == tmp_path / "r"


@pytest.mark.long
def test_callbacks_that_return_none_do_not_change_the_run(tmp_path):
    from helpers import final_state_bytes

    kw = dict(steps=300, seed=5, checkpoint_interval=150, log_interval=100, **TINY)
    plain = m2td3.train("InvertedPendulum-1", "m2td3", run_dir=tmp_path / "plain", **kw)
    seen: list[api.Snapshot] = []
    watched = m2td3.train(
        "InvertedPendulum-1", "m2td3", run_dir=tmp_path / "cb", callbacks=[seen.append], **kw
    )
    assert final_state_bytes(plain.path) == final_state_bytes(watched.path)
    assert [s.step for s in seen if s.event == "checkpoint"] == [150, 300]
    assert {s.step for s in seen if s.event == "log"} == {100, 200, 300}
    first = next(s for s in seen if s.event == "checkpoint")
    assert first.checkpoint == 150 and first.policy().step == 150


@pytest.mark.long
def test_stop_ends_early_and_resume_reaches_the_uninterrupted_run(tmp_path):
    from helpers import final_state_bytes

    kw = dict(steps=400, seed=6, checkpoint_interval=100, log_interval=100, **TINY)
    full = m2td3.train("InvertedPendulum-1", "td3", run_dir=tmp_path / "full", **kw)

    def stop_at_200(snapshot: api.Snapshot) -> str | None:
        return "stop" if snapshot.step >= 200 else None

    early = m2td3.train(
        "InvertedPendulum-1", "td3", run_dir=tmp_path / "early", callbacks=[stop_at_200], **kw
    )
    assert not early.finished and early.checkpoints[-1] < 400
    early.resume()
    assert early.finished and final_state_bytes(early.path) == final_state_bytes(full.path)
