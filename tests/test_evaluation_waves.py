"""Grid evaluation in waves: the wave size and the worker count change the speed, never a bit."""

from __future__ import annotations

import numpy as np
import pytest

from m2td3.errors import M2TD3Error
from m2td3.evaluation import engine
from m2td3.evaluation.engine import run_episodes
from m2td3.evaluation.grid import evaluate_policy

SCENARIO = "Hopper-2"  # a hopper driven by tanh(obs) falls within tens of steps, at varied times
POINTS = 2  # 4 grid points
EPISODES = 3  # 12 grid episodes + 3 at the reference ω: 15 in all


def shape_sensitive_policy(obs: np.ndarray) -> np.ndarray:
    """Row-wise, but (like XLA's kernels) its last bits depend on the batch shape and the row's
    position, so the engine must always call it on the same shape with each episode at the same
    row; a 1e-9 action change alters a MuJoCo return's bits."""
    obs = np.asarray(obs, np.float64)
    rows = np.arange(len(obs))[:, None]
    return np.tanh(obs[:, :3] + 1e-9 * np.sin(7.0 * len(obs) + rows))


class RecordedShapes:
    """:func:`shape_sensitive_policy`, remembering the shape of every batch it is called on."""

    def __init__(self) -> None:
        self.shapes: set[tuple[int, ...]] = set()

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        self.shapes.add(np.shape(obs))
        return shape_sensitive_policy(obs)


def evaluate(act, wave_size: int, workers: int):
    return evaluate_policy(
        act, SCENARIO, POINTS, EPISODES, seed=3, workers=workers, wave_size=wave_size
    )


def test_results_are_identical_for_any_wave_size_and_worker_count():
    recorded = RecordedShapes()
    # All 15 episodes resident at once in one process: what the engine did before waves.
    baseline = evaluate(recorded, wave_size=100, workers=1)
    assert baseline.lengths.max() < 200  # short episodes
    assert len(np.unique(baseline.lengths)) > 3  # ragged ends inside every wave
    assert len(np.unique(baseline.returns)) == baseline.returns.size  # nothing trivially equal
    assert not np.isin(baseline.reference_returns, baseline.returns).any()
    # 1: a new episode on a reused env every time; 4: ragged (15 = 3·4 + 3 with one worker,
    # 2·4 + 7 with two), grid and reference episodes mixed in a wave; 100: more than the grid.
    for wave_size in (1, 4, 100):
        for workers in (1, 2):
            if (wave_size, workers) == (100, 1):
                continue
            waves = evaluate(recorded, wave_size, workers)
            np.testing.assert_array_equal(waves.returns, baseline.returns)
            np.testing.assert_array_equal(waves.lengths, baseline.lengths)
            np.testing.assert_array_equal(waves.reference_returns, baseline.reference_returns)
            np.testing.assert_array_equal(waves.reference_lengths, baseline.reference_lengths)
    assert recorded.shapes == {(15, 11)}  # fewer episodes than a policy block: one block


def test_policy_blocks_keep_their_shape_and_rows_across_waves(monkeypatch):
    """15 episodes in blocks of 4 rows (the last padded): waves of 3 episodes per worker straddle
    blocks, and every call still has the block's shape."""
    monkeypatch.setattr(engine, "POLICY_BLOCK", 4)
    recorded = RecordedShapes()
    baseline = evaluate(recorded, wave_size=100, workers=1)
    for wave_size, workers in ((1, 1), (3, 1), (3, 2), (100, 2)):
        waves = evaluate(recorded, wave_size, workers)
        np.testing.assert_array_equal(waves.returns, baseline.returns)
        np.testing.assert_array_equal(waves.reference_returns, baseline.reference_returns)
        np.testing.assert_array_equal(waves.lengths, baseline.lengths)
    assert recorded.shapes == {(4, 11)}
    # The layout matters to this policy: 15-row calls give other bits.
    monkeypatch.setattr(engine, "POLICY_BLOCK", 64)
    assert not np.array_equal(evaluate(recorded, 100, 1).returns, baseline.returns)


def test_a_jax_actor_gives_the_same_bits_in_any_wave():
    import jax
    import jax.numpy as jnp

    from m2td3.algorithms.networks import Actor

    actor = Actor(3, 1.0)
    params = actor.init(jax.random.PRNGKey(7), jnp.zeros((1, 11)))
    forward = jax.jit(actor.apply)

    def act(obs: np.ndarray) -> np.ndarray:
        return np.asarray(forward(params, np.asarray(obs, np.float32)))

    alone = evaluate(act, wave_size=1, workers=1)
    together = evaluate(act, wave_size=100, workers=1)
    np.testing.assert_array_equal(alone.returns, together.returns)
    np.testing.assert_array_equal(alone.reference_returns, together.reference_returns)


def test_environments_are_reused_across_waves(monkeypatch):
    from m2td3.scenarios import vector

    made: list[object] = []
    make = vector.make_omega_env

    def counting_make(*args, **kwargs):
        made.append(args[0])
        return make(*args, **kwargs)

    monkeypatch.setattr(vector, "make_omega_env", counting_make)
    omegas = [np.array([1.0, 1.0]), np.array([2.0, 0.5]), np.array([3.0, 3.0]), None, None]
    finished: list[tuple[int, int]] = []
    returns, lengths = run_episodes(
        shape_sensitive_policy,
        SCENARIO,
        omegas,
        seeds=[11, 12, 13, 14, 15],
        workers=1,
        progress=lambda done, total: finished.append((done, total)),
        wave_size=2,
    )
    # Waves [0, 1], [2, 3 (reference)], [4 (reference)] on the same two sub-envs.
    assert len(made) == 2
    assert np.all(lengths > 0) and np.all(returns != 0.0)
    assert finished[-1] == (5, 5)
    assert [done for done, _ in finished] == sorted(done for done, _ in finished)

    # A reused sub-env back at the model's own value gives a fresh env's bits (a policy that
    # does not depend on the batch shape, since the batches differ here).
    def smooth(obs):
        return np.tanh(np.asarray(obs)[:, :3])

    reused, _ = run_episodes(smooth, SCENARIO, omegas, [11, 12, 13, 14, 15], 1, wave_size=2)
    fresh, _ = run_episodes(smooth, SCENARIO, [None], [15], workers=1)
    assert fresh[0] == reused[4]


@pytest.mark.parametrize("backend", ["native", "gymnasium"])
def test_the_backend_changes_no_bit_of_a_grid(backend):
    baseline = evaluate(shape_sensitive_policy, wave_size=4, workers=1)
    other = evaluate_policy(
        shape_sensitive_policy, SCENARIO, POINTS, EPISODES, seed=3, workers=2, backend=backend
    )
    np.testing.assert_array_equal(other.returns, baseline.returns)
    np.testing.assert_array_equal(other.reference_returns, baseline.reference_returns)


@pytest.mark.parametrize("bad", [0, -3, 2.5, True, "8"])
def test_a_bad_wave_size_is_a_one_line_error(bad):
    with pytest.raises(M2TD3Error, match=r"wave_size must be an integer >= 1") as error:
        evaluate_policy(shape_sensitive_policy, SCENARIO, POINTS, EPISODES, wave_size=bad)
    assert "\n" not in str(error.value)
    with pytest.raises(M2TD3Error, match=r"wave_size must be an integer >= 1"):
        run_episodes(shape_sensitive_policy, SCENARIO, [None], [0], wave_size=bad)
