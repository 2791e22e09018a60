"""The evaluation protocol (SPEC §5), the worst-case search, reports, figures and videos."""

from __future__ import annotations

import json
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest

from m2td3.errors import M2TD3Error
from m2td3.evaluation.engine import rollout_seed, run_episodes
from m2td3.evaluation.grid import REFERENCE_POINT, evaluate_policy
from m2td3.evaluation.runs import evaluate_run
from m2td3.evaluation.search import search_worst_case
from m2td3.reporting.report import write_report
from m2td3.reporting.tables import aggregate, find_runs
from m2td3.run_folder import (
    ReportFolder,
    RunFolder,
    TrainConfig,
    read_json,
    run_name,
    write_bytes,
    write_json,
)
from m2td3.run_folder.grid import GridEvaluation
from m2td3.run_folder.request import EvaluationRequest
from m2td3.scenarios import SCENARIOS
from m2td3.training.loop import train


def pd_controller(obs: np.ndarray) -> np.ndarray:
    """A hand-written InvertedPendulum policy, elementwise so batch and single rows agree."""
    obs = np.asarray(obs, np.float64)
    return np.clip(2.0 * obs[..., 1:2] + 0.3 * obs[..., 3:4] + 0.1 * obs[..., 0:1], -3.0, 3.0)


def test_grid_order_and_aggregates():
    evaluation = evaluate_policy(
        pd_controller, "InvertedPendulum-2", points_per_dim=3, episodes=2, workers=1
    )
    omega_set = SCENARIOS["InvertedPendulum-2"].uncertainty_set
    np.testing.assert_array_equal(evaluation.omegas, omega_set.grid(3))
    assert evaluation.returns.shape == (9, 2) and evaluation.reference_returns.shape == (2,)


def test_aggregates_of_known_returns():
    """R_worst, R_average, R_ref and the worst ω of returns written by hand."""
    omegas = np.array([[1.0], [16.0], [31.0]])
    returns = np.array([[10.0, 30.0], [1.0, 3.0], [4.0, 6.0]])  # point means 20, 2, 5
    evaluation = GridEvaluation(
        "InvertedPendulum-1", omegas, returns, np.ones_like(returns), np.array([7.0, 9.0]),
        np.ones(2), points_per_dim=3, seed=0,
    )  # fmt: skip
    assert evaluation.worst == 2.0 and evaluation.average == pytest.approx(9.0)
    assert evaluation.worst_omega.tolist() == [16.0] and evaluation.reference == 8.0


def test_engine_equals_a_plain_loop_over_environments():
    """Ragged episode ends included: heavy poles fall early, light ones last longer."""
    evaluation = evaluate_policy(
        pd_controller, "InvertedPendulum-1", points_per_dim=4, episodes=3, seed=5, workers=1
    )
    expected = np.zeros((4, 3))
    for p, omega in enumerate(SCENARIOS["InvertedPendulum-1"].uncertainty_set.grid(4)):
        for e in range(3):
            env = gym.make("m2td3/InvertedPendulum-1-v0")
            obs, _ = env.reset(seed=rollout_seed(5, p, e), options={"omega": omega})
            done = False
            while not done:
                obs, reward, terminated, truncated, _ = env.step(pd_controller(obs))
                expected[p, e] += reward
                done = terminated or truncated
    np.testing.assert_array_equal(evaluation.returns, expected)
    assert len(np.unique(evaluation.lengths)) > 1  # episodes really end at different steps
    env = gym.make("m2td3/InvertedPendulum-1-v0")
    env.reset(seed=rollout_seed(5, REFERENCE_POINT, 0))  # reference episodes use the nominal ω
    np.testing.assert_array_equal(
        env.unwrapped.omega, SCENARIOS["InvertedPendulum-1"].uncertainty_set.reference
    )


def test_results_do_not_depend_on_the_number_of_workers():
    two = evaluate_policy(
        lambda o: np.tanh(np.asarray(o)[..., :3]),
        "Hopper-2",
        points_per_dim=2,
        episodes=3,
        workers=2,
        seed=1,
    )
    one_b = evaluate_policy(
        lambda o: np.tanh(np.asarray(o)[..., :3]),
        "Hopper-2",
        points_per_dim=2,
        episodes=3,
        workers=1,
        seed=1,
    )
    np.testing.assert_array_equal(two.returns, one_b.returns)
    np.testing.assert_array_equal(two.reference_returns, one_b.reference_returns)
    np.testing.assert_array_equal(two.lengths, one_b.lengths)


def test_worst_case_search_stays_in_omega_and_reports_only_measured_values():
    for scenario, start in (("InvertedPendulum-1", [31.0]), ("InvertedPendulum-2", [31.0, 1.0])):
        omega_set = SCENARIOS[scenario].uncertainty_set
        result = search_worst_case(
            pd_controller, scenario, np.array(start), 500.0, episodes=2, budget=12, workers=1
        )
        assert 1 <= len(result.evaluated_values) <= 12
        assert all(omega_set.contains(w) for w in result.evaluated_omegas)
        assert result.best_value in result.evaluated_values
        index = int(np.argmin(result.evaluated_values))
        np.testing.assert_array_equal(result.best_omega, result.evaluated_omegas[index])
        # Re-measuring the reported point with the same episodes gives the reported value.
        seeds = [rollout_seed(0, 2_000_000, e) for e in range(2)]
        again, _ = run_episodes(pd_controller, scenario, [result.best_omega] * 2, seeds, 1)
        assert again.mean() == pytest.approx(result.best_value)
        assert result.improved == (result.best_value < 500.0)


def test_bad_evaluation_inputs():
    with pytest.raises(M2TD3Error, match="points_per_dim must be an integer >= 2"):
        evaluate_policy(pd_controller, "InvertedPendulum-1", points_per_dim=1)
    with pytest.raises(M2TD3Error, match="unknown scenario"):
        evaluate_policy(pd_controller, "Pendulum-1")
    with pytest.raises(M2TD3Error, match="episodes must be an integer >= 1"):
        evaluate_policy(pd_controller, "InvertedPendulum-1", episodes=0)
    with pytest.raises(M2TD3Error, match="outside"):
        search_worst_case(pd_controller, "InvertedPendulum-1", np.array([40.0]), 0.0)


@pytest.fixture(scope="module")
def trained_run(tmp_path_factory) -> Path:
    run = tmp_path_factory.mktemp("runs") / "ip"
    config = TrainConfig.create(
        "InvertedPendulum-1",
        "m2td3",
        steps=400,
        checkpoint_interval=200,
        log_interval=100,
        overrides={"start_steps": 150, "hidden": (16, 16)},
    )
    train(config, run)
    return run


def test_evaluate_run_writes_curves_and_skips_finished_work(trained_run):
    run = RunFolder(trained_run)
    summary = evaluate_run(
        trained_run, EvaluationRequest.build(checkpoints="all", points=3, episodes=2, workers=1)
    )
    assert [c.step for c in summary.checkpoints] == [200, 400]
    stored = GridEvaluation.load(run.grid(400))
    assert summary.last.worst == stored.worst
    assert stored.meta["algorithm"] == "m2td3"
    stamp = run.grid(200).with_suffix(".npz").stat().st_mtime_ns
    evaluate_run(
        trained_run, EvaluationRequest.build(checkpoints="all", points=3, episodes=2, workers=1)
    )
    assert run.grid(200).with_suffix(".npz").stat().st_mtime_ns == stamp
    assert read_json(run.evaluation_summary)["last"]["step"] == 400


def test_evaluate_run_bad_input(trained_run, tmp_path):
    with pytest.raises(M2TD3Error, match="no run folder"):
        evaluate_run(tmp_path / "missing", EvaluationRequest.build())
    with pytest.raises(
        M2TD3Error, match="has no checkpoint at step 7; choose last, all or steps among 200, 400"
    ):
        evaluate_run(trained_run, EvaluationRequest.build(checkpoints=[7]))
    broken = RunFolder(tmp_path / "broken")  # a config and one unreadable policy checkpoint
    write_json(broken.config, read_json(RunFolder(trained_run).config))
    broken.checkpoints.mkdir()
    broken.policy(100).write_bytes(b"not msgpack")
    with pytest.raises(M2TD3Error, match="has no checksum manifest"):
        evaluate_run(broken.root, EvaluationRequest.build(points=2, episodes=1))
    broken.rebuild_manifest(400)  # recorded as it is: the bytes are still checked
    with pytest.raises(M2TD3Error, match="corrupt policy checkpoint"):
        evaluate_run(broken.root, EvaluationRequest.build(points=2, episodes=1))


def test_render_writes_a_video(trained_run, tmp_path):
    from m2td3.evaluation.render import render_video
    from m2td3.run_folder import load_policy

    path, total = render_video(
        load_policy(trained_run),
        "InvertedPendulum-1",
        np.array([5.0]),
        tmp_path / "v.gif",
        max_steps=20,
    )
    assert path.stat().st_size > 1000 and total > 0
    with pytest.raises(M2TD3Error, match=r"must end in \.mp4 or \.gif"):
        render_video(pd_controller, "InvertedPendulum-1", None, tmp_path / "v.avi")


def _synthetic_run(
    root: Path, scenario: str, algorithm: str, seed: int, worst: float, points: int = 3
) -> RunFolder:
    """A 1000-step run folder with an evaluation (3 points per dim, 2 episodes) whose numbers
    are known: grid point p has mean return worst + p, the reference worst + 100."""
    run = RunFolder(root / run_name(scenario, algorithm, seed))
    config = TrainConfig.create(scenario, algorithm, seed=seed, steps=1000)
    write_json(run.config, config.to_json())
    write_json(run.summary, {"steps": 1000, "episodes": 1, "last_episode_returns": []})
    omega_set = SCENARIOS[scenario].uncertainty_set
    grid = omega_set.grid(points)
    returns = np.repeat((worst + np.arange(len(grid)))[:, None], 2, axis=1).astype(float)
    evaluation = GridEvaluation(
        scenario,
        grid,
        returns,
        np.ones_like(returns, int),
        np.array([worst + 100.0, worst + 100.0]),
        np.ones(2, int),
        points,
        0,
        {"step": 1000, "algorithm": algorithm},
    )
    evaluation.save(run.grid(1000))
    curve = [
        {
            "step": s,
            "worst": worst * s / 1000,
            "average": evaluation.average * s / 1000,
            "reference": worst + 100.0,
            "worst_omega": grid[0].tolist(),
            "scenario": scenario,
            "policy_sha256": "0" * 64,
            "points_per_dim": points,
            "episodes": 2,
            "seed": 0,
        }
        for s in (500, 1000)
    ]
    write_json(
        run.evaluation_summary,
        {
            "scenario": scenario,
            "algorithm": algorithm,
            "seed": seed,
            "preset": "paper",
            "checkpoints": curve,
            "last": curve[-1],
            "search": None,
        },
    )
    log = "".join(
        json.dumps(
            {
                "kind": "train",
                "step": s,
                "candidate_omega": [list(grid[0])] * 5,
                "candidate_prob": [0.2] * 5,
                "worst_candidate": 0,
            }
        )
        + "\n"
        for s in (500, 1000)
    )
    write_bytes(run.metrics, log.encode())
    return run


#: What a synthetic run's row label adds to the algorithm: its budget is not the scenario's and
#: its evaluation is not the protocol's (10 points per dim, 30 episodes).
SYNTHETIC = ", 1k steps, eval 3 pts × 2 ep, eval seed 0"


def test_report_tables_from_synthetic_runs(tmp_path):
    for seed, worst in enumerate((10.0, 20.0, 30.0)):
        _synthetic_run(tmp_path, "Hopper-1", "m2td3", seed, worst)
    _synthetic_run(tmp_path, "Hopper-1", "dr", 0, 5.0)
    records, left_out = find_runs([tmp_path])
    assert len(records) == 4 and left_out == []
    rows = aggregate(records)
    by_label = {r["algorithm"]: r for r in rows}
    assert set(by_label) == {"m2td3" + SYNTHETIC, "dr" + SYNTHETIC}
    m2 = by_label["m2td3" + SYNTHETIC]
    assert m2["seeds"] == 3 and m2["worst"] == pytest.approx(20.0)
    assert m2["worst_se"] == pytest.approx(10.0 / np.sqrt(3))  # std 10, n = 3
    assert m2["reference"] == pytest.approx(120.0)
    assert m2["average"] == pytest.approx(20.0 + 1.0)  # 3 grid means: worst + 0, 1, 2
    dr = by_label["dr" + SYNTHETIC]
    assert dr["seeds"] == 1 and np.isnan(dr["worst_se"])  # one seed: no standard error
    report = ReportFolder(tmp_path / "report")
    result = write_report([tmp_path], report.root)
    markdown = report.table_md.read_text()
    m2_line = f"| Hopper-1 | m2td3{SYNTHETIC} | 3 | 20.0 ± 5.8 | 21.0 ± 5.8 | 120.0 ± 5.8 |"
    assert m2_line in markdown
    assert f"| Hopper-1 | dr{SYNTHETIC} | 1 | 5.0 | 6.0 | 105.0 |" in markdown
    csv_lines = report.table_csv.read_text().splitlines()
    assert csv_lines[0].startswith("scenario,algorithm,seeds,worst,worst_se")
    assert len(csv_lines) == 3
    assert all(path.stat().st_size > 5000 for path in result["figures"])


@pytest.mark.parametrize("scenario", ["Hopper-2", "Hopper-3"])
def test_landscape_figures_for_2d_and_3d(tmp_path, scenario):
    _synthetic_run(tmp_path, scenario, "m2td3", 0, 1.0)
    _synthetic_run(tmp_path, scenario, "dr", 0, 2.0)
    report = ReportFolder(tmp_path / "out")
    result = write_report([tmp_path], report.root)
    assert report.figure("omega_landscape", scenario) in result["figures"]
    assert report.figure("learning_curves", scenario) in result["figures"]
    assert all(p.stat().st_size > 5000 for p in result["figures"])


def test_report_without_evaluations_is_a_clear_error(tmp_path):
    with pytest.raises(M2TD3Error, match="no evaluated run"):
        find_runs([tmp_path])
    with pytest.raises(M2TD3Error, match="no such run or folder"):
        find_runs([tmp_path / "nope"])
