"""Child jobs (docs/architecture.md, "Child jobs"): the background evaluator and the sweep's steps
give their child a job spec (one JSON document), and the child calls the workflow with it. The
specs read back to the very requests and settings the parent meant (the ones the command line's
flags made before), and a bad spec fails in one line."""

from __future__ import annotations

import subprocess
from pathlib import Path

import pytest

import m2td3.children as children
from m2td3.errors import M2TD3Error
from m2td3.run_folder.job import evaluate_job, read_spec, spec_text
from m2td3.run_folder.request import Adaptive, EvaluationRequest, parse_checkpoints
from m2td3.scenarios.protocol import LEARNING_CURVE, PAPER, Protocol
from m2td3.training.background import EvaluateEvery
from m2td3.workflows import JOB_MODULE
from m2td3.workflows.jobs import KINDS, main, prepared
from m2td3.workflows.sweep import expand


def test_an_evaluation_spec_reads_back_to_its_request(tmp_path):
    requests = [
        EvaluationRequest(),
        EvaluationRequest(Protocol(3, 2, 7), [100, 200], workers=1, wave_size=8),
        EvaluationRequest(checkpoints=300, adaptive=Adaptive(0.05, "own"), search=True),
    ]
    for request in requests:
        text = spec_text(evaluate_job(tmp_path / "run", request))
        spec = read_spec(text, KINDS)
        assert spec == {"kind": "evaluate", "run_dir": str(tmp_path / "run"),
                        "request": request.to_json()}  # fmt: skip
        assert EvaluationRequest.from_json(spec["request"]) == request
        job = prepared(text)  # the workflow the command line's door calls, with that request
        assert job.func.__name__ == "evaluate_runs"
        assert job.args == ([str(tmp_path / "run")], request)
        assert job.keywords == {"progress": False}


def test_the_background_evaluation_asks_what_its_command_asked(tmp_path):
    """The request of one checkpoint's background evaluation is the one that ``m2td3 evaluate
    RUN --checkpoints STEP --points P --episodes E --seed S --workers 1`` built."""
    every = EvaluateEvery(200, 2, 1, job=JOB_MODULE)
    flags = EvaluationRequest.build(points=2, episodes=1, seed=LEARNING_CURVE.seed,
                                    checkpoints=parse_checkpoints("400"), workers=1)  # fmt: skip
    assert every.request(400) == flags
    assert EvaluateEvery(200, job=JOB_MODULE).request(200).protocol == LEARNING_CURVE
    with pytest.raises(M2TD3Error, match="evaluate-every job must name a module"):
        EvaluateEvery(200, job="m2td3 workflows")


def test_a_sweep_jobs_specs_ask_what_its_commands_asked(tmp_path):
    """The sweep's steps: the training builds the job's own config, the evaluation is the
    job's request (``--checkpoints all --points 10 --episodes E --seed 0 --workers 1``), which
    ``done`` checks; the force setting's attack takes the command's defaults, written out."""
    [job] = expand(["td3"], ["InvertedPendulum-1"], [3], scale=0.0005, episodes=2,
                   overrides={"hidden": "8,8"})  # fmt: skip
    train, evaluate = job.specs(tmp_path)
    settings = prepared(spec_text(train)).args[0]
    assert settings.config() == job.config()
    assert settings.hyperparameters["hidden"] == (8, 8)
    assert prepared(spec_text(train)).keywords["run_dir"] == str(tmp_path / job.name)
    flags = EvaluationRequest.build(checkpoints="all", points=PAPER.points_per_dim, episodes=2,
                                    seed=PAPER.seed, workers=1)  # fmt: skip
    assert job.request == flags
    assert prepared(spec_text(evaluate)).args == ([str(tmp_path / job.name)], flags)
    [force] = expand(["td3"], ["HopperAdv"], [0], scale=0.01, episodes=5)
    force_train, attack = force.specs(tmp_path)
    assert "evaluate_every" not in force_train["settings"]  # an attack, never the grid
    bound = prepared(spec_text(attack))
    assert bound.func.__name__ == "attack_runs"
    # attack_runs(runs, checkpoint, repeats, steps, record_every, episodes, seed)
    assert bound.args == ([str(tmp_path / force.name)], "last", 3, force.adversary_steps,
                          max(force.adversary_steps // 20, 1), 5, PAPER.seed)  # fmt: skip


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("{not json", "bad job spec: not JSON"),
        ("[1, 2]", "bad job spec: expected a JSON object, got list"),
        ('{"kind": "render"}', "bad job spec: kind 'render' is none of attack, evaluate, train"),
        ('{"kind": "evaluate", "request": {}}', "bad evaluate job spec: missing 'points_per_dim'"),
        ('{"kind": "train", "settings": {"colour": 1}}', "bad train job spec: .*colour"),
        (
            '{"kind": "evaluate", "run_dir": "r", "request": {"points_per_dim": 1, "episodes": 1, '
            '"seed": 0}}',
            "points must be an integer >= 2",
        ),
    ],
)
def test_a_bad_spec_is_one_line(text, message, capsys):
    with pytest.raises(SystemExit) as exit:
        main([text])
    assert exit.value.code == 2
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1, err
    assert err.startswith("error: ")
    with pytest.raises(M2TD3Error, match=message):
        prepared(text)


def test_a_child_job_with_a_bad_spec_fails_with_one_line(tmp_path):
    """In a child, as the background evaluator and the sweep start it: status 2 and one line,
    the last the parent reads; a spec naming no run folder fails in the workflow, as one line
    too."""
    specs = [
        '{"kind": "evaluate", "run_dir": 5}',
        spec_text(evaluate_job(tmp_path / "missing", EvaluationRequest())),
    ]
    started = [
        children.start(JOB_MODULE, spec, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        for spec in specs
    ]
    outputs = [child.communicate(timeout=120) for child in started]
    assert [child.returncode for child in started] == [2, 2]
    for (out, err), why in zip(outputs, ["bad evaluate job spec", "no run folder to evaluate"]):
        assert out == "" and len(err.strip().splitlines()) == 1, err
        assert err.startswith(f"error: {why}"), err
    assert str(tmp_path / "missing") in outputs[1][1]
    assert not Path(tmp_path / "missing").exists()
