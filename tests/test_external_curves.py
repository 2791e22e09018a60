"""Learning curves for any policy (issue 31, item 2): ``m2td3 evaluate --policy SPEC --step N``
calls a factory's ``step`` parameter with each checkpoint step, one curve point each, added to
the folder's earlier points; the workers rebuild the same checkpoint; the report draws the curve
beside ours, against its own steps."""

from __future__ import annotations

import importlib.util
import json
import os
import re
import shlex
from pathlib import Path

import numpy as np
import pytest
from helpers import fake_evaluated_run, run_cli

from m2td3.evaluation.grid import evaluate_policy
from m2td3.reporting.figures import learning_curve_figure
from m2td3.reporting.report import write_report
from m2td3.reporting.tables import find_runs
from m2td3.run_folder import RunFolder, TrainConfig, write_json
from m2td3.run_folder.grid import GridEvaluation
from m2td3.run_folder.summary import EvaluationSummary

IP = "InvertedPendulum-1"
TINY = ["--points", "2", "--episodes", "1", "--no-progress"]

#: A linear controller whose gain grows with the checkpoint step (and the train seed); every
#: call of the factory is logged with the process and the step, so the workers' rebuilds show.
CURVES = """
import os
import numpy as np

LOG = {log!r}


def make_act(train_seed: int = 0, step: int = 999):
    with open(LOG, "a") as log:
        log.write(f"{{os.getpid()}} {{step}}\\n")
    gain = step / 20 + train_seed / 10

    def act(obs):
        u = gain * (2.0 * obs[:, 1:2] + 0.3 * obs[:, 3:4])
        return np.clip(u, -3, 3).astype(np.float32)

    return act


def needs_a_step(step: int):
    return make_act(step=step)


def plain():
    return lambda obs: np.zeros((len(obs), 1), np.float32)
"""


@pytest.fixture
def policy(tmp_path):
    path = tmp_path / "curves.py"
    path.write_text(CURVES.format(log=str(tmp_path / "calls.log")))
    return path


def _evaluate(policy, attr, capsys, monkeypatch, *extra):
    args = ["evaluate", "--policy", f"{policy}:{attr}", "--scenario", IP, *TINY, *extra]
    return run_cli(args, capsys, monkeypatch)


def _module(path: Path):
    spec = importlib.util.spec_from_file_location("curves_direct", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _summary(folder: Path) -> EvaluationSummary:
    return EvaluationSummary.read(RunFolder(folder).evaluation_summary)


def assert_same(a: GridEvaluation, b: GridEvaluation) -> None:
    for name in ("returns", "lengths", "reference_returns", "reference_lengths"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name), err_msg=name)


def test_steps_evaluated_in_two_calls_form_one_curve(policy, tmp_path, capsys, monkeypatch):
    out = tmp_path / "curve"
    for step in ("20", "10"):  # the later call adds a lower step: points stay in step order
        code, stdout, err = _evaluate(
            policy, "make_act", capsys, monkeypatch, "--step", step, "--out", str(out),
            "--label", "lin", "--workers", "1",
        )  # fmt: skip
        assert code == 0, err
        assert err == ""  # nothing dropped, nothing to say
    assert "step 20: R_worst" in stdout  # the highest step evaluated is the last
    summary = _summary(out)
    assert [c.step for c in summary.checkpoints] == [10, 20] and summary.last.step == 20
    assert summary.algorithm == "lin" and summary.preset == "external"
    record = json.loads(RunFolder(out).external.read_text())
    assert record["stepped"] is True and record["train_seed"] == 0
    module = _module(policy)
    run = RunFolder(out)
    grids = {}
    for point in summary.checkpoints:
        grids[point.step] = cached = GridEvaluation.load(run.grid(point.step))
        assert cached.meta["step"] == point.step
        direct = evaluate_policy(module.make_act(step=point.step), IP, 2, 1, 0, workers=1)
        assert_same(cached, direct)  # bit for bit: each step's own act
        assert (point.worst, point.average) == (direct.worst, direct.average)
    assert not np.array_equal(grids[10].returns, grids[20].returns)  # two policies, two points

    # the same steps in one call with two workers: the workers rebuild each step's checkpoint
    (tmp_path / "calls.log").unlink()
    both = tmp_path / "workers"
    code, _, err = _evaluate(policy, "make_act", capsys, monkeypatch, "--step", "10,20",
                             "--out", str(both), "--label", "lin", "--workers", "2")  # fmt: skip
    assert code == 0, err
    assert [c.step for c in _summary(both).checkpoints] == [10, 20]
    for step in (10, 20):
        assert_same(GridEvaluation.load(RunFolder(both).grid(step)), grids[step])
    calls = [line.split() for line in (tmp_path / "calls.log").read_text().splitlines()]
    in_workers = {(pid, step) for pid, step in calls if int(pid) != os.getpid()}
    assert {step for _, step in in_workers} == {"10", "20"}  # never the factory's default 999

    # a step evaluated again replaces its own point; the others stay
    code, _, err = _evaluate(policy, "make_act", capsys, monkeypatch, "--step", "20",
                             "--out", str(out), "--label", "lin", "--workers", "1")  # fmt: skip
    assert code == 0, err
    assert [c.step for c in _summary(out).checkpoints] == [10, 20]


def test_a_step_the_policy_cannot_take_is_refused_in_one_line(
    policy, tmp_path, capsys, monkeypatch
):
    """The pseudo-replication of --train-seed, along the step axis: every step would evaluate
    the same policy, a flat curve of one model."""
    monkeypatch.chdir(tmp_path)
    code, _, err = _evaluate(policy, "plain", capsys, monkeypatch, "--step", "10,20")
    assert code == 2 and err.count("\n") == 1, err
    assert "--step: " in err and "is not a factory with a step parameter" in err
    Path("act.py").write_text("import numpy as np\n\ndef act(obs):\n    return 0 * obs[:, :1]\n")
    code, _, err = run_cli(["evaluate", "--policy", "act.py:act", "--scenario", IP, *TINY,
                            "--step", "10"], capsys, monkeypatch)  # fmt: skip
    assert code == 2 and "is not a factory with a step parameter" in err
    # a factory whose step has no default needs --step
    code, _, err = _evaluate(policy, "needs_a_step", capsys, monkeypatch)
    assert code == 2 and err.count("\n") == 1 and "give --step" in err, err
    for bad in ("10,x", "-5", "", "1.5"):
        code, _, err = _evaluate(policy, "make_act", capsys, monkeypatch, "--step", bad)
        assert code == 2 and err.count("\n") == 1 and "--step takes checkpoint steps" in err
    assert not Path("runs").exists()  # nothing written by any of them
    # a run folder records its own checkpoints: --step is for --policy only
    run = fake_evaluated_run(tmp_path, "run", TrainConfig.create(IP, "td3"), 1.0)
    code, _, err = run_cli(["evaluate", str(run), "--step", "10"], capsys, monkeypatch)
    assert code == 2 and "--step" in err and "for --policy only" in err


def test_a_level_and_a_curve_do_not_mix_and_other_settings_are_named(
    policy, tmp_path, capsys, monkeypatch
):
    monkeypatch.chdir(tmp_path)
    code, _, err = _evaluate(policy, "make_act", capsys, monkeypatch, "--label", "lin")
    assert code == 0, err
    folder = Path("runs/external") / f"{IP}__lin__s0"  # one folder for every step of a label
    assert [c.step for c in _summary(folder).checkpoints] == [0]  # a level, at no step
    code, _, err = _evaluate(policy, "make_act", capsys, monkeypatch, "--label", "lin",
                             "--step", "10")  # fmt: skip
    assert code == 2 and err.count("\n") == 1 and "without --step (a level" in err, err
    code, _, err = _evaluate(policy, "make_act", capsys, monkeypatch, "--label", "lin",
                             "--step", "10,30", "--overwrite")  # fmt: skip
    assert code == 0, err
    assert [c.step for c in _summary(folder).checkpoints] == [10, 30]
    assert not RunFolder(folder).grid(0).with_suffix(".npz").exists()  # no grid without a point
    code, _, err = _evaluate(policy, "make_act", capsys, monkeypatch, "--label", "lin")
    assert code == 2 and "holds the learning curve of this policy" in err
    # other settings would drop the other steps' points: refused, every grid kept (issue 43,
    # case 6); with --overwrite they are dropped, and named
    code, _, err = _evaluate(policy, "make_act", capsys, monkeypatch, "--label", "lin",
                             "--step", "30", "--seed", "1")  # fmt: skip
    assert code == 2 and err.count("\n") == 1, err
    assert "would drop (step 10: other points, episodes or seed)" in err
    assert [c.step for c in _summary(folder).checkpoints] == [10, 30]
    assert RunFolder(folder).grid(10).with_suffix(".npz").exists()
    code, _, err = _evaluate(policy, "make_act", capsys, monkeypatch, "--label", "lin",
                             "--step", "30", "--seed", "1", "--overwrite")  # fmt: skip
    assert code == 0
    assert "earlier curve points dropped (step 10: other points, episodes or seed)" in err
    assert [c.step for c in _summary(folder).checkpoints] == [30]
    # another policy in the folder of the label still needs --overwrite
    code, _, err = _evaluate(policy, "needs_a_step", capsys, monkeypatch, "--label", "lin",
                             "--step", "40")  # fmt: skip
    assert code == 2 and "another policy" in err


def test_the_python_door_takes_steps_and_a_failed_call_leaves_the_curve_as_it_was(
    policy, tmp_path, monkeypatch
):
    import m2td3.evaluation.external as external
    from m2td3.evaluation.external import parse_steps
    from m2td3.run_folder.request import EvaluationRequest
    from m2td3.workflows.external import evaluate_spec

    out = tmp_path / "curve"
    settings = dict(points=2, episodes=1, workers=1)
    request = EvaluationRequest.build(**settings, checkpoints=[20, 10])
    summary, folder = evaluate_spec(f"{policy}:make_act", IP, request, out, "lin", notice=print)
    assert folder == out and [c.step for c in summary.checkpoints] == [10, 20]
    before = RunFolder(out).evaluation_summary.read_bytes()
    real, calls = external.evaluate_request, []

    def interrupted(*args, **kwargs):
        calls.append(args)
        if len(calls) == 2:
            raise KeyboardInterrupt  # Ctrl-C while the second new step runs
        return real(*args, **kwargs)

    monkeypatch.setattr(external, "evaluate_request", interrupted)
    request = EvaluationRequest.build(**settings, checkpoints=parse_steps("30,40"))
    with pytest.raises(KeyboardInterrupt):
        evaluate_spec(f"{policy}:make_act", IP, request, out, "lin", notice=print)
    assert RunFolder(out).evaluation_summary.read_bytes() == before  # both points kept
    assert not RunFolder(out).grid(30).with_suffix(".npz").exists()  # nothing half-written


def test_the_report_draws_an_external_curve_beside_ours(policy, tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    for seed in ("0", "1"):
        code, _, err = _evaluate(policy, "make_act", capsys, monkeypatch, "--label", "lin",
                                 "--train-seed", seed, "--step", "10,20,40")  # fmt: skip
        assert code == 0, err
    ours = fake_evaluated_run(Path("runs"), "ours", TrainConfig.create(IP, "td3", steps=400), 5.0)
    summary = json.loads(RunFolder(ours).evaluation_summary.read_text())
    first = {**summary["last"], "step": 200, "worst": 2.0}
    summary["checkpoints"] = [first, summary["last"]]
    write_json(RunFolder(ours).evaluation_summary, summary)

    report = write_report(["runs"], "report")
    assert "report/learning_curves_InvertedPendulum-1.png" in map(str, report["figures"])
    [row] = [r for r in report["rows"] if r["algorithm"].startswith("lin")]
    assert row["seeds"] == 2  # the train seeds of one label, one row, at their highest step
    records, _ = find_runs([Path("runs")])
    groups: dict[str, list] = {}
    for record in records:
        groups.setdefault(record.label, []).append(record)
    drawn = learning_curve_figure(IP, groups)
    left = drawn.figure.axes[0]
    [theirs] = [line for line in left.lines if line.get_label().startswith("lin")]
    assert list(theirs.get_xdata()) == [10, 20, 40]  # its own steps on the x axis
    lin = [r for r in records if r.label.startswith("lin")]
    mean_last = np.mean([r.summary.last.worst for r in lin])
    assert theirs.get_ydata()[-1] == pytest.approx(mean_last)  # the mean over train seeds
    [mine] = [line for line in left.lines if line.get_label().startswith("td3")]
    assert list(mine.get_xdata()) == [200, 400]


def _fenced(text: str, language: str) -> list[str]:
    return re.findall(rf"^```{language}\n(.*?)^```", text, flags=re.S | re.M)


def test_the_sb3_learning_curve_of_the_docs_runs(tmp_path, monkeypatch, capsys):
    """docs/evaluation.md's SB3 learning curve as written, opt-in like tests/test_docs_sb3.py
    (skipped unless stable-baselines3 is installed); the budgets only are cut: 300 training
    steps, a checkpoint every 100 (``--step 100,200,300``), a 2-point grid, one episode."""
    pytest.importorskip("stable_baselines3")
    text = (Path(__file__).resolve().parents[1] / "docs" / "evaluation.md").read_text()
    [policy_file] = [b for b in _fenced(text, "python") if b.startswith("# sb3_policy.py")]
    [training] = [b for b in _fenced(text, "python") if "model.learn(" in b]
    [command] = [
        line.strip()
        for b in _fenced(text, "bash")
        for line in b.replace("\\\n", " ").splitlines()  # continued lines joined
        if line.strip().startswith("m2td3 evaluate --policy sb3_policy.py:make_act --step")
    ]
    steps = "250000,500000,750000,1000000"
    assert steps in command and "$s" in command and training.count("save_freq=250_000") == 1
    monkeypatch.chdir(tmp_path)
    (tmp_path / "sb3_policy.py").write_text(policy_file)
    cut = training.replace("total_timesteps=1_000_000", "total_timesteps=300")
    exec(compile(cut.replace("save_freq=250_000", "save_freq=100"), "training", "exec"), {})
    for seed in ("0", "1"):
        given = command.replace(steps, "100,200,300").replace("$s", seed).split("#")[0]
        args = [*shlex.split(given)[1:], "--points", "2", "--episodes", "1"]
        code, _, err = run_cli(args, capsys, monkeypatch)
        assert code == 0, err
        folder = tmp_path / "runs" / "external" / f"Hopper-2__sb3-td3__s{seed}"
        assert [c.step for c in _summary(folder).checkpoints] == [100, 200, 300]
    report = write_report(["runs"], "report")
    assert "report/learning_curves_Hopper-2.png" in map(str, report["figures"])
