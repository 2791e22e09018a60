"""Learning checks on probe problems whose optimal values are known (seconds each).

The learners are driven directly through their pure functions with synthetic replay data, so
each probe isolates one piece of the maths: the deterministic policy gradient, bootstrapping
through truncation versus termination, and the max-min solution of M2TD3.
"""

from __future__ import annotations

import numpy as np
import pytest
from helpers import PROBE_HP, fit, maximin_probe_action, transition_rows

from m2td3.algorithms import EnvSpec, make_algorithm


def _critic_q(algorithm, state, obs, action, omega):
    return np.asarray(algorithm.q1(state, obs, action, omega))


@pytest.mark.long
@pytest.mark.parametrize("name", ["td3", "dr"])
def test_one_step_bandit_policy_finds_the_optimal_action(name):
    """r = -(a - 0.3)², terminal: μ* = 0.3 and Q*(s, 0.3) = 0."""
    spec = EnvSpec(2, 1, 1.0, np.array([0.0]), np.array([1.0]), np.array([0.5]))
    rng = np.random.default_rng(0)
    n = 5000
    obs = np.ones((n, 2))  # one state: a pure bandit
    action = rng.uniform(-1, 1, size=(n, 1))
    rows = transition_rows(
        spec, obs, action, -((action[:, 0] - 0.3) ** 2), obs, np.ones(n), np.full((n, 1), 0.5)
    )
    algorithm = make_algorithm(name, spec, PROBE_HP, 10_000)
    state = fit(algorithm, rows, 2000)
    probe_obs = np.ones((64, 2), np.float32)
    mu = np.asarray(algorithm.act(state.nets.actor, probe_obs))
    assert np.abs(mu - 0.3).max() < 0.05
    q = _critic_q(
        algorithm,
        state,
        probe_obs,
        np.full((64, 1), 0.3, np.float32),
        np.full((64, 1), 0.5, np.float32),
    )
    assert np.abs(q).max() < 0.05


@pytest.mark.long
@pytest.mark.parametrize(("terminated", "value"), [(0.0, 2.0), (1.0, 1.0)])
def test_bootstrapping_stops_at_termination_only(terminated, value):
    """r = 1 forever from one state, γ = 0.5: a truncated (non-terminal) transition bootstraps,
    Q* = 1/(1 - γ) = 2; a terminal one does not, Q* = 1."""
    spec = EnvSpec(1, 1, 1.0, np.array([0.0]), np.array([1.0]), np.array([0.5]))
    n = 1000
    obs = np.ones((n, 1))
    action = np.random.default_rng(0).uniform(-1, 1, size=(n, 1))
    rows = transition_rows(
        spec, obs, action, np.ones(n), obs, np.full(n, terminated), np.full((n, 1), 0.5)
    )
    hp = PROBE_HP.replace(gamma=0.5, tau=0.05)
    algorithm = make_algorithm("td3", spec, hp, 10_000)
    state = fit(algorithm, rows, 1500)
    q = _critic_q(
        algorithm,
        state,
        np.ones((16, 1), np.float32),
        np.linspace(-1, 1, 16, dtype=np.float32)[:, None],
        np.zeros((16, 1), np.float32),
    )
    np.testing.assert_allclose(q, value, atol=0.08)


def test_m2td3_learns_the_max_min_action():
    assert abs(maximin_probe_action("m2td3") - 0.5) < 0.08


def test_dr_learns_the_average_case_action_instead():
    assert abs(maximin_probe_action("dr") - 0.25) < 0.1
