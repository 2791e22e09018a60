"""Adaptive worst-case evaluation (issue 30, part 2): the protocol's episodes in rounds over the
points still in play; every point kept to the end has the full protocol's mean bit for bit."""

from __future__ import annotations

import math

import numpy as np
import pytest
from helpers import run_cli

from m2td3.errors import M2TD3Error
from m2td3.evaluation.adaptive import (
    adaptive_returns,
    check_bound,
    check_delta,
    in_play_after,
    neighbourhood_spread,
    neighbourhood_sum,
    replay,
    rounds,
)
from m2td3.evaluation.external import load_external_policy
from m2td3.evaluation.grid import evaluate_policy
from m2td3.evaluation.runs import evaluate_run
from m2td3.reporting.report import write_report
from m2td3.run_folder import RunFolder, TrainConfig
from m2td3.run_folder.grid import GridEvaluation
from m2td3.run_folder.request import EvaluationRequest
from m2td3.training.loop import train

POLICY = """
import numpy as np

def make_act():
    def act(obs):
        obs = np.asarray(obs, np.float64)
        return np.tanh(0.5 * obs[:, :3])
    return act
"""


def test_the_rounds_and_delta():
    assert rounds(30) == [5, 10, 20, 30]
    assert rounds(12) == [2, 4, 8, 12] and rounds(2) == [2] and rounds(1) == [1]
    for bad in (0, 1, 1.5, -0.1, True, "0.01"):
        with pytest.raises(M2TD3Error, match=r"delta must be a number in \(0, 1\)"):
            check_delta(bad)


def test_the_bound_by_hand():
    """Point 0 is far below the others: they leave play; points whose intervals overlap the
    smallest upper bound stay."""
    returns = np.array([[0.0, 1.0, 2.0, np.nan], [10.0, 11.0, 12.0, np.nan],
                        [2.0, 3.0, 4.0, np.nan]])  # fmt: skip
    playing = np.ones(3, bool)
    t = 2.0
    # n = 3 of N = 4: half width t·s·sqrt((N - n) / (n·N)) = 2·1·sqrt(1/12) = 0.577
    half = t * 1.0 * math.sqrt(1 / 12)  # 0.577
    # upper bounds 1.58, 11.58, 3.58; lower bounds 0.42, 10.42, 2.42: only point 0 stays
    assert 3.0 - half > 1.0 + half
    assert in_play_after(returns, playing, 3, 4, t).tolist() == [True, False, False]
    # t = 10: half width 2.89; point 2's lower bound 0.11 is below point 0's upper 3.89
    assert in_play_after(returns, playing, 3, 4, 10.0).tolist() == [True, False, True]


def test_the_neighbourhood_of_a_grid_point():
    """Within one grid step along every axis, itself included: 9 points at the centre of a 3×3
    grid, 4 at a corner, 6 on an edge; in 3-D, 27 inside and 8 at a corner."""
    sums = neighbourhood_sum(np.ones(9), (3, 3)).reshape(3, 3)
    assert sums.tolist() == [[4, 6, 4], [6, 9, 6], [4, 6, 4]]
    cube = neighbourhood_sum(np.ones(64), (4, 4, 4)).reshape(4, 4, 4)
    assert cube[1, 1, 1] == 27 and cube[0, 0, 0] == 8 and cube[0, 1, 1] == 18
    ramp = neighbourhood_sum(np.arange(5.0), (5,))  # 1-D: left, itself, right
    assert ramp.tolist() == [1, 3, 6, 9, 7]


def test_the_neighbourhood_spread_by_hand():
    """Pooled over the neighbourhood, weighted by degrees of freedom; a point whose own spread
    is larger keeps its own."""
    returns = np.array([[0.0, 2.0, np.nan],  # n 2, variance 2
                        [0.0, 0.0, 0.0],  # n 3, variance 0
                        [0.0, 6.0, 12.0]])  # n 3, variance 36  # fmt: skip
    sd, dof = neighbourhood_spread(returns, (3,))
    assert dof.tolist() == [3, 5, 4]  # (1 + 2), (1 + 2 + 2), (2 + 2)
    pooled = [(1 * 2 + 2 * 0) / 3, (1 * 2 + 2 * 0 + 2 * 36) / 5, (2 * 0 + 2 * 36) / 4]
    np.testing.assert_allclose(sd**2, [max(2.0, pooled[0]), pooled[1], max(36.0, pooled[2])])


def test_a_noisy_point_among_quiet_ones_keeps_its_own_spread():
    """The neighbours bound takes the larger of a point's own and its neighbourhood's spread, so
    a point whose first returns vary more than its neighbours' is not excluded on their spread.
    Here the centre of a 5×5 grid starts high and wide, then falls: its full mean is the minimum.
    Pooled alone over its 9 neighbours (sd ≈ 21, t ≈ 4.4) its lower bound after 5 episodes would
    be ≈ 123, above the others' ≈ 100, and it would leave play; with its own sd (≈ 62) it stays."""
    rng = np.random.default_rng(1)
    full = 100.0 + rng.normal(0.0, 0.1, size=(25, 30))
    full[12, :5] = [100.0, 250.0, 130.0, 200.0, 120.0]
    full[12, 5:] = 70.0 + rng.normal(0.0, 0.1, size=25)
    assert np.argmin(full.mean(axis=1)) == 12
    seen, _ = replay(full, 0.01, (5, 5))
    assert not np.isnan(seen[12]).any()
    counts = np.full(25, 5)
    sd, dof = neighbourhood_spread(full[:, :5], (5, 5))
    pooled_only = np.sqrt(neighbourhood_sum((counts - 1) * full[:, :5].var(axis=1, ddof=1),
                                            (5, 5)) / dof)  # fmt: skip
    assert sd[12] > 2.5 * pooled_only[12]


def test_the_bound_and_the_grid_shape_are_checked():
    for bad in ("pooled", None, 1):
        with pytest.raises(M2TD3Error, match="bound must be one of neighbours, own"):
            check_bound(bad)
    with pytest.raises(M2TD3Error, match=r"a grid of shape \(3, 3\) does not have 10 points"):
        adaptive_returns(lambda *_: None, 10, 30, 0.01, (3, 3))


def test_the_neighbours_bound_saves_more_than_the_own_on_a_smooth_landscape():
    """On a smooth 2-D landscape with a few episodes' noise, pooling the spread over 9 points
    (more degrees of freedom, a smaller t quantile) leaves fewer points in play after the first
    round than each point's own 4 degrees of freedom, and both keep the minimum."""
    rng = np.random.default_rng(2)
    x, y = np.meshgrid(np.linspace(0, 1, 10), np.linspace(0, 1, 10), indexing="ij")
    levels = (300.0 + 200.0 * (x**2 + y**2)).ravel()
    full = levels[:, None] + rng.normal(0.0, 20.0, size=(100, 30))
    own, own_sizes = replay(full, 0.01, (10, 10), "own")
    pooled, pooled_sizes = replay(full, 0.01, (10, 10), "neighbours")
    assert pooled_sizes[1] < own_sizes[1]
    best = int(np.argmin(full.mean(axis=1)))
    assert not np.isnan(own[best]).any() and not np.isnan(pooled[best]).any()


def test_replay_keeps_the_minimum_and_saves_on_a_clear_landscape():
    rng = np.random.default_rng(0)
    levels = np.linspace(100.0, 1000.0, 100)
    full = levels[:, None] + rng.normal(0.0, 5.0, size=(100, 30))
    seen, sizes = replay(full, 0.01)
    complete = ~np.isnan(seen).any(axis=1)
    assert np.argmin(full.mean(axis=1)) in np.flatnonzero(complete)
    np.testing.assert_array_equal(seen[complete], full[complete])
    assert sizes[0] == 100 and sizes[-1] < 10  # most points left after the first round
    assert np.isnan(seen).mean() > 0.75
    noise_only = 500.0 + rng.normal(0.0, 5.0, size=(20, 30))  # no point can be excluded
    _, sizes = replay(noise_only, 0.01)
    assert sizes == [20, 20, 20, 20]


@pytest.fixture(scope="module")
def policy_file(tmp_path_factory):
    path = tmp_path_factory.mktemp("adaptive") / "tanh_policy.py"
    path.write_text(POLICY)
    return f"{path}:make_act"


def test_adaptive_keeps_the_full_protocols_bits_in_one_process_and_in_workers(policy_file):
    act, _ = load_external_policy(policy_file, "Hopper-2")
    full = evaluate_policy(act, "Hopper-2", 5, 30, seed=2, workers=1)
    adaptive = evaluate_policy(act, "Hopper-2", 5, 30, seed=2, workers=1, adaptive=0.05)
    run = np.isfinite(adaptive.returns)
    np.testing.assert_array_equal(adaptive.returns[run], full.returns[run])
    np.testing.assert_array_equal(adaptive.lengths[run], full.lengths[run])
    np.testing.assert_array_equal(adaptive.reference_returns, full.reference_returns)
    assert adaptive.complete[full.worst_index]
    assert adaptive.worst == full.worst and (adaptive.worst_omega == full.worst_omega).all()
    record = adaptive.adaptive
    assert record["delta"] == 0.05 and record["episodes_full"] == 750
    assert record["bound"] == "neighbours"
    assert record["episodes_run"] == int(run.sum()) and record["points_in_play"][0] == 25
    assert (adaptive.lengths[~run] == -1).all()
    in_workers = evaluate_policy(act, "Hopper-2", 5, 30, seed=2, workers=2, adaptive=0.05)
    np.testing.assert_array_equal(in_workers.returns, adaptive.returns)


def test_an_adaptive_grid_saves_and_loads_as_such(policy_file, tmp_path):
    act, _ = load_external_policy(policy_file, "Hopper-2")
    adaptive = evaluate_policy(act, "Hopper-2", 3, 12, seed=2, workers=1, adaptive=0.5)
    adaptive.save(tmp_path / "grid")
    loaded = GridEvaluation.load(tmp_path / "grid")
    assert loaded.adaptive == adaptive.adaptive
    assert loaded.worst == adaptive.worst and loaded.average == adaptive.average
    np.testing.assert_array_equal(loaded.returns, adaptive.returns)


@pytest.fixture(scope="module")
def small_run(tmp_path_factory):
    folder = tmp_path_factory.mktemp("adaptive_run") / "run"
    config = TrainConfig.create(
        "Hopper-2", "td3", steps=300, checkpoint_interval=300,
        overrides={"start_steps": 100, "hidden": (8, 8), "batch_size": 16, "buffer_size": 1000},
    )  # fmt: skip
    train(config, folder)
    return folder


def _copy(source, target):
    import shutil

    shutil.copytree(source, target)
    return target


def test_a_cached_full_evaluation_answers_an_adaptive_one_and_is_never_replaced(
    small_run, tmp_path
):
    run = _copy(small_run, tmp_path / "run")
    full = evaluate_run(
        run, EvaluationRequest.build(checkpoints="last", points=3, episodes=6, workers=1)
    ).last
    assert full.adaptive is None
    again = evaluate_run(
        run,
        EvaluationRequest.build(checkpoints="last", points=3, episodes=6, workers=1, adaptive=0.05),
    ).last
    assert again == full  # the exact, cached grid
    assert GridEvaluation.load(RunFolder(run).grid(300)).adaptive is None


def test_an_adaptive_evaluation_is_marked_and_a_full_request_replaces_it(small_run, tmp_path):
    run = _copy(small_run, tmp_path / "run")
    adaptive = evaluate_run(
        run,
        EvaluationRequest.build(checkpoints="last", points=3, episodes=6, workers=1, adaptive=0.05),
    ).last
    assert adaptive.adaptive["delta"] == 0.05
    report = write_report([run], tmp_path / "report")
    assert "adaptive δ=0.05" in report["rows"][0]["algorithm"]
    full = evaluate_run(
        run, EvaluationRequest.build(checkpoints="last", points=3, episodes=6, workers=1)
    ).last
    assert full.adaptive is None and full.worst == adaptive.worst
    assert GridEvaluation.load(RunFolder(run).grid(300)).adaptive is None


def test_the_cli_evaluates_adaptively_and_says_so(small_run, tmp_path, capsys, monkeypatch):
    run = _copy(small_run, tmp_path / "run")
    args = ["evaluate", str(run), "--points", "3", "--episodes", "6", "--workers", "1",
            "--no-progress", "--adaptive", "--delta", "0.05"]  # fmt: skip
    code, out, err = run_cli(args, capsys, monkeypatch)
    assert code == 0, err
    assert "adaptive (δ = 0.05):" in out and "grid episodes run" in out
    code, out, err = run_cli([*args, "--full-average"], capsys, monkeypatch)
    assert code == 0 and "adaptive (δ" not in out, err
    code, _, err = run_cli([*args[:-1], "2"], capsys, monkeypatch)
    assert code == 2 and "delta must be a number in (0, 1)" in err


def test_the_api_takes_adaptive(policy_file):
    import m2td3

    act, _ = load_external_policy(policy_file, "Hopper-2")
    result = m2td3.evaluate(act, "Hopper-2", points=3, episodes=6, workers=1, adaptive=True)
    assert result.grid is not None and result.grid.adaptive["delta"] == 0.01
