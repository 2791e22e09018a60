"""One evaluation request (issue 39 items 1, 2, 6) and the cases of issue 43 in the evaluation's
path: options that do not apply refused (case 12), a full row's curve without adaptive points
(case 13), an external curve's grids never deleted without --overwrite (cases 5 and 6), NumPy
numbers taken as numbers (case 19)."""

from __future__ import annotations

import dataclasses
import subprocess
import sys
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
from helpers import run_cli

import m2td3
from m2td3.errors import M2TD3Error, NamesOptions
from m2td3.run_folder import RunFolder, TrainConfig
from m2td3.run_folder.request import Adaptive, EvaluationRequest
from m2td3.run_folder.summary import EvaluationSummary
from m2td3.scenarios.protocol import PAPER, Protocol

IP = "InvertedPendulum-1"
TINY = ["--points", "2", "--episodes", "1", "--workers", "1", "--no-progress"]


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory) -> Path:
    """A run with checkpoints at steps 200 and 400."""
    folder = tmp_path_factory.mktemp("request") / "run"
    m2td3.train(
        IP, "td3", steps=400, checkpoint_interval=200, run_dir=folder, start_steps=100,
        hidden=(8, 8), batch_size=16, buffer_size=1000,
    )  # fmt: skip
    return folder


def _copy(source: Path, target: Path) -> Path:
    import shutil

    shutil.copytree(source, target)
    return target


def _files(folder: Path) -> list[str]:
    return sorted(str(p.relative_to(folder)) for p in folder.rglob("*") if p.is_file())


# -- the request ---------------------------------------------------------------------------------
def test_the_protocol_defaults_are_written_once():
    """The paper's protocol is a named value; the doors', the engine's and the sweep's defaults
    read it (a new default grid size is one line, in scenarios/protocol.py)."""
    import inspect

    from m2td3.evaluation.grid import evaluate_policy
    from m2td3.workflows.sweep import Job

    assert (PAPER.points_per_dim, PAPER.episodes, PAPER.seed) == (10, 30, 0)
    assert EvaluationRequest().protocol == PAPER == EvaluationRequest.build().protocol
    for function in (m2td3.evaluate, m2td3.Run.evaluate, evaluate_policy):
        parameters = inspect.signature(function).parameters
        points = parameters.get("points", parameters.get("points_per_dim"))
        assert points.default == PAPER.points_per_dim
        assert parameters["episodes"].default == PAPER.episodes
    job = Job("td3", IP, 0, 1000)
    assert job.protocol == PAPER
    evaluate = job.specs(Path("/nonexistent"))[-1]  # its evaluation step, as the child gets it
    assert evaluate["kind"] == "evaluate"
    assert EvaluationRequest.from_json(evaluate["request"]).protocol == PAPER


def test_a_request_is_checked_once_on_creation_and_is_frozen():
    request = EvaluationRequest.build(points=3, episodes=2, seed=5, adaptive=0.05, workers=2)
    assert request.protocol == Protocol(3, 2, 5) and request.adaptive == Adaptive(0.05)
    with pytest.raises(dataclasses.FrozenInstanceError):
        request.workers = 9  # type: ignore[misc]
    assert EvaluationRequest.from_json(request.to_json()) == request
    for kwargs, message in [
        ({"points": 1}, "points must be an integer >= 2, got 1"),
        ({"episodes": 0}, "episodes must be an integer >= 1, got 0"),
        ({"workers": 0}, "workers must be an integer >= 1 (or left out: one per core), got 0"),
        ({"adaptive": 1.5}, "delta must be a number in (0, 1), got 1.5"),
        ({"backend": "gpu"}, "backend takes native or mjx, got 'gpu'"),
        ({"backend": "mjx", "adaptive": True}, "backend mjx runs the full grid only"),
        ({"checkpoints": "first"}, "checkpoints takes last, all, a step"),
    ]:
        with pytest.raises(NamesOptions) as error:
            EvaluationRequest.build(**kwargs)
        assert str(error.value).startswith(message) and "--" not in str(error.value)


def test_the_command_line_names_its_flags_and_the_api_its_arguments(run_dir, capsys, monkeypatch):
    """Issue 39 item 6: no message raised below the doors names a flag; each door names its own
    word for the setting."""
    for flag, api, value in [("--points", "points", 1), ("--search-budget", "search_budget", 0)]:
        code, _, err = run_cli(["evaluate", str(run_dir), flag, str(value), "--no-progress"],
                               capsys, monkeypatch)  # fmt: skip
        assert code == 2 and err.startswith(f"error: {flag} must be an integer"), err
        with pytest.raises(M2TD3Error, match=f"^{api} must be an integer"):
            m2td3.load_run(run_dir).evaluate(**{api: value})


def test_divergence_is_known_by_its_type(tmp_path):
    from m2td3.errors import NonFinite
    from m2td3.scenarios import get_scenario

    with pytest.raises(NonFinite):
        get_scenario(IP).uncertainty_set.validate([float("nan")])


# -- case 12: options that do not apply ------------------------------------------------------------
@pytest.mark.parametrize("extra", [["--delta", "0.5"], ["--full-average"]])
def test_delta_or_full_average_without_adaptive_is_refused(extra, run_dir, tmp_path, capsys,
                                                           monkeypatch):  # fmt: skip
    run = _copy(run_dir, tmp_path / "run")
    before = _files(run)
    code, out, err = run_cli(["evaluate", str(run), *TINY, *extra], capsys, monkeypatch)
    assert code == 2 and err.count("\n") == 1 and out == "", err
    assert f"{extra[0]}: with --adaptive only" in err
    assert _files(run) == before  # nothing evaluated
    code, _, err = run_cli(["evaluate", str(run), *TINY, "--adaptive", *extra], capsys,
                           monkeypatch)  # fmt: skip
    assert code == 0, err


# -- case 13: a full row's curve holds full points only -----------------------------------------
def test_a_full_evaluation_after_an_adaptive_one_keeps_no_adaptive_point(
    run_dir, tmp_path, capsys, monkeypatch
):
    run = _copy(run_dir, tmp_path / "run")
    args = ["evaluate", str(run), "--points", "3", "--episodes", "6", "--workers", "1",
            "--no-progress"]  # fmt: skip
    code, _, err = run_cli([*args, "--checkpoints", "all", "--adaptive"], capsys, monkeypatch)
    assert code == 0, err
    summary = EvaluationSummary.read(RunFolder(run).evaluation_summary)
    assert [(c.step, c.adaptive is not None) for c in summary.checkpoints] == [
        (200, True),
        (400, True),
    ]
    code, _, err = run_cli([*args, "--checkpoints", "400"], capsys, monkeypatch)
    assert code == 0, err
    summary = EvaluationSummary.read(RunFolder(run).evaluation_summary)
    assert summary.last.adaptive is None
    assert [(c.step, c.adaptive) for c in summary.checkpoints] == [(400, None)]
    assert "step 200 left out of the curve: evaluated adaptively" in err
    assert RunFolder(run).grid(200).with_suffix(".npz").exists()  # its grid is kept
    # an adaptive request with the same δ takes it back from the cache
    code, _, err = run_cli([*args, "--checkpoints", "all", "--adaptive"], capsys, monkeypatch)
    summary = EvaluationSummary.read(RunFolder(run).evaluation_summary)
    assert [c.step for c in summary.checkpoints] == [200, 400]


# -- cases 5 and 6: an external curve's grids ------------------------------------------------------
FACTORY = """
import numpy as np


def make_act(step: int):
    def act(obs):
        return np.clip(step / 100 * obs[:, 1:2], -3, 3).astype(np.float32)

    return act
"""


def _external(path, capsys, monkeypatch, *extra):
    args = ["evaluate", "--policy", f"{path}:make_act", "--scenario", IP, "--out", "curve",
            "--label", "lin", *TINY, *extra]  # fmt: skip
    return run_cli(args, capsys, monkeypatch)


def _curve_steps() -> list[int]:
    return [c.step for c in EvaluationSummary.read(RunFolder(Path("curve")).evaluation_summary)
            .checkpoints]  # fmt: skip


def _grids() -> list[int]:
    return sorted(int(p.stem[5:]) for p in Path("curve/evaluation").glob("grid_*.npz"))


def test_an_edited_source_file_deletes_no_earlier_grid_without_overwrite(tmp_path, capsys,
                                                                        monkeypatch):  # fmt: skip
    """Case 5: steps 100 and 200, a comment added to the factory's file, then --step 300."""
    monkeypatch.chdir(tmp_path)
    policy = tmp_path / "factory.py"
    policy.write_text(FACTORY)
    code, _, err = _external(policy, capsys, monkeypatch, "--step", "100,200")
    assert code == 0, err
    policy.write_text(FACTORY + "\n# a comment\n")
    code, _, err = _external(policy, capsys, monkeypatch, "--step", "300")
    assert code == 2 and err.count("\n") == 1, err
    assert "steps 100, 200: the policy's source file changed" in err and "overwrite" in err
    assert _grids() == [100, 200] and _curve_steps() == [100, 200]
    code, _, err = _external(policy, capsys, monkeypatch, "--step", "100,200,300")
    assert code == 0 and _grids() == [100, 200, 300] and _curve_steps() == [100, 200, 300]


def test_other_settings_delete_no_earlier_grid_without_overwrite(tmp_path, capsys, monkeypatch):
    """Case 6: steps 100 and 200, then --step 300 --episodes 1 (other settings)."""
    monkeypatch.chdir(tmp_path)
    policy = tmp_path / "factory.py"
    policy.write_text(FACTORY)
    code, _, err = _external(policy, capsys, monkeypatch, "--step", "100,200", "--episodes", "2")
    assert code == 0, err
    code, _, err = _external(policy, capsys, monkeypatch, "--step", "300", "--episodes", "1")
    assert code == 2 and err.count("\n") == 1, err
    assert "steps 100, 200: other points, episodes or seed" in err
    assert _grids() == [100, 200] and _curve_steps() == [100, 200]
    code, _, err = _external(policy, capsys, monkeypatch, "--step", "300", "--episodes", "1",
                             "--overwrite")  # fmt: skip
    assert code == 0 and "earlier curve points dropped" in err
    assert _grids() == [300] and _curve_steps() == [300]


# -- case 19: NumPy numbers are numbers -----------------------------------------------------------
def test_numpy_scalars_are_taken_wherever_python_numbers_are(run_dir, tmp_path):
    def act(obs):
        return np.clip(obs[:, 1:2], -3, 3)

    plain = m2td3.evaluate(act, IP, points=2, episodes=3, workers=1, adaptive=0.05)
    numpy = m2td3.evaluate(act, IP, points=np.int64(2), episodes=np.int64(3),
                           workers=np.int64(1), adaptive=np.float32(0.05))  # fmt: skip
    assert numpy.grid.adaptive["delta"] == 0.05 and type(numpy.points_per_dim) is int
    np.testing.assert_array_equal(numpy.grid.returns, plain.grid.returns)
    run = m2td3.load_run(_copy(run_dir, tmp_path / "run"))
    worst = run.evaluate(points=2, episodes=1, workers=1, checkpoints=np.int64(400))
    assert worst.step == 400
    assert run.evaluate(points=2, episodes=1, workers=1, checkpoints=[np.int64(200)]).step == 200

    from m2td3.workflows.train import background_evaluation

    config = TrainConfig.create(IP, "td3", steps=400, checkpoint_interval=200)
    settings = background_evaluation(config, np.int64(200), np.int64(2), np.int64(3))
    assert (settings.every, settings.points, settings.episodes) == (200, 2, 3)
    assert type(settings.every) is int


# -- item 2: one name per meaning ----------------------------------------------------------------
def test_the_demo_names_the_grid_by_its_points_in_all_and_per_dimension(capsys, monkeypatch):
    """The demo printed "10-point grid" for a 2-D grid of 100 points."""
    import m2td3.workflows.demo as demo

    trained = SimpleNamespace(steps=100, run_dir=Path("d"), steps_per_second=1.0)
    made = demo.DemoResult(
        trained=trained, parameter_names=("a", "b"), candidates=np.zeros((1, 2)),
        probabilities=np.ones(1), report={"rows": [], "figures": []}, episodes=3, n_points=100,
    )  # fmt: skip
    monkeypatch.setattr(demo, "demo", lambda *args, **kwargs: made)
    code, out, err = run_cli(["demo", "--episodes", "3"], capsys, monkeypatch)
    assert code == 0, err
    # the title wraps over a narrow table: compare the words
    assert "100-point grid of Ω (10 per dimension) × 3 episodes" in " ".join(out.split())


def test_the_adaptive_and_cost_totals_are_n_points():
    import inspect

    from m2td3.evaluation.adaptive import adaptive_returns
    from m2td3.evaluation.cost import grid_cost

    assert "n_points" in inspect.signature(adaptive_returns).parameters
    assert grid_cost("Hopper-2", 10, 30)["n_points"] == 100


def test_the_floors_hold_for_the_protocol():
    """scenarios/protocol.py sits in the scenarios' floor: importing it loads no evaluation."""
    code = ("import sys, m2td3.scenarios.protocol; "
            "print(any(m.startswith('m2td3.evaluation') for m in sys.modules))")  # fmt: skip
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"


def test_advice_names_the_doors_own_options(tmp_path, capsys, monkeypatch):
    """Issue 39 item 6 and issue 43's "messages that advise an action describe one that works":
    the API is told ``yes=True`` and no ``--clip-actions`` it does not have; the command line its
    flags, from the main process and from an evaluation worker alike."""

    def too_large(obs):
        return np.full((len(obs), 1), 5.0)

    with pytest.raises(M2TD3Error) as error:
        m2td3.evaluate(too_large, IP, points=2, episodes=1, workers=1)
    assert "outside the action space" in str(error.value) and "--" not in str(error.value)
    assert "clip its actions into the space in the function" in str(error.value)
    with pytest.raises(M2TD3Error, match=r"give yes=True to start it, or lower points or episodes"):
        m2td3.evaluate(too_large, "Hopper-2", points=3000, episodes=30)
    monkeypatch.chdir(tmp_path)
    # in range on the dummy batch, outside it on real observations: met in the workers
    Path("big.py").write_text(
        "import numpy as np\n\n\ndef act(obs):\n"
        "    return np.where(np.abs(obs[:, :1]) > 0, 9.0, 0.0)\n"
    )
    args = ["evaluate", "--policy", "big.py:act", "--scenario", IP, "--points", "2",
            "--episodes", "2", "--workers", "2", "--oversubscribe", "--no-progress"]  # fmt: skip
    code, _, err = run_cli(args, capsys, monkeypatch)
    assert code == 2 and err.count("\n") == 1, err
    assert "give --clip-actions to clip its actions" in err
