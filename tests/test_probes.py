"""Learning checks on probe problems whose optimal values are known (seconds each).

The learners are driven directly through their pure functions with synthetic replay data, so
each probe isolates one piece of the maths: the deterministic policy gradient, bootstrapping
through truncation versus termination, and the max-min solution of M2TD3.
"""

from __future__ import annotations

import jax
import numpy as np
import pytest

from m2td3.algorithms import EnvSpec, Hyperparameters, make_algorithm
from m2td3.algorithms.base import transition_layout

PROBE_HP = Hyperparameters(
    hidden=(32, 32), lr_actor=1e-3, lr_critic=1e-3, lr_omega=1e-2, start_steps=0
)


def _rows(spec, obs, action, reward, next_obs, terminated, omega):
    layout = transition_layout(spec)
    rows = np.zeros((len(obs), max(c.stop for c in layout.values())), np.float32)
    for name, value in dict(
        obs=obs,
        action=action,
        reward=reward[:, None],
        next_obs=next_obs,
        terminated=terminated[:, None],
        omega=omega,
    ).items():
        rows[:, layout[name]] = value
    return rows


def _fit(algorithm, rows, updates, seed=0):
    state = algorithm.init(jax.random.PRNGKey(seed))
    rng = np.random.default_rng(seed)
    for t in range(1, updates + 1):
        batch = rows[rng.integers(0, len(rows), size=algorithm.hp.batch_size)]
        state, _ = algorithm.update(state, batch, np.int32(t), np.int32(1))
    return state


def _critic_q(algorithm, state, obs, action, omega):
    from m2td3.algorithms.learner import Parts

    parts = Parts(
        algorithm.spec, algorithm.hp, algorithm.total_steps, use_omega=algorithm.critic_uses_omega
    )
    return np.asarray(parts.q1(state.nets.critic, obs, action, omega))


@pytest.mark.parametrize("name", ["td3", "dr"])
def test_one_step_bandit_policy_finds_the_optimal_action(name):
    """r = -(a - 0.3)², terminal: μ* = 0.3 and Q*(s, 0.3) = 0."""
    spec = EnvSpec(2, 1, 1.0, np.array([0.0]), np.array([1.0]), np.array([0.5]))
    rng = np.random.default_rng(0)
    n = 5000
    obs = np.ones((n, 2))  # one state: a pure bandit
    action = rng.uniform(-1, 1, size=(n, 1))
    rows = _rows(
        spec, obs, action, -((action[:, 0] - 0.3) ** 2), obs, np.ones(n), np.full((n, 1), 0.5)
    )
    algorithm = make_algorithm(name, spec, PROBE_HP, 10_000)
    state = _fit(algorithm, rows, 2000)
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


@pytest.mark.parametrize(("terminated", "value"), [(0.0, 2.0), (1.0, 1.0)])
def test_bootstrapping_stops_at_termination_only(terminated, value):
    """r = 1 forever from one state, γ = 0.5: a truncated (non-terminal) transition bootstraps,
    Q* = 1/(1 - γ) = 2; a terminal one does not, Q* = 1."""
    spec = EnvSpec(1, 1, 1.0, np.array([0.0]), np.array([1.0]), np.array([0.5]))
    n = 1000
    obs = np.ones((n, 1))
    action = np.random.default_rng(0).uniform(-1, 1, size=(n, 1))
    rows = _rows(spec, obs, action, np.ones(n), obs, np.full(n, terminated), np.full((n, 1), 0.5))
    hp = PROBE_HP.replace(gamma=0.5, tau=0.05)
    algorithm = make_algorithm("td3", spec, hp, 10_000)
    state = _fit(algorithm, rows, 1500)
    q = _critic_q(
        algorithm,
        state,
        np.ones((16, 1), np.float32),
        np.linspace(-1, 1, 16, dtype=np.float32)[:, None],
        np.zeros((16, 1), np.float32),
    )
    np.testing.assert_allclose(q, value, atol=0.08)


def _maximin_probe(name, updates=3000, seed=0):
    from m2td3.algorithms import preset_hyperparameters

    """r(a, ω) = -(a - ω³)², ω ∈ [0, 1], terminal. The worst case min_ω r is maximised at
    a* = 0.5 (value -0.25); the average over U(Ω) is maximised at a = E[ω³] = 1/4."""
    spec = EnvSpec(1, 1, 1.0, np.array([0.0]), np.array([1.0]), np.array([0.5]))
    rng = np.random.default_rng(seed)
    n = 20_000
    obs = np.ones((n, 1))
    action = rng.uniform(-1, 1, size=(n, 1))
    omega = rng.uniform(0, 1, size=(n, 1))
    reward = -((action[:, 0] - omega[:, 0] ** 3) ** 2)
    rows = _rows(spec, obs, action, reward, obs, np.ones(n), omega)
    hp = preset_hyperparameters("paper", name).replace(
        hidden=PROBE_HP.hidden,
        lr_actor=PROBE_HP.lr_actor,
        lr_critic=PROBE_HP.lr_critic,
        lr_omega=PROBE_HP.lr_omega,
        start_steps=0,
    )
    algorithm = make_algorithm(name, spec, hp, 10_000)
    state = _fit(algorithm, rows, updates, seed)
    return float(np.asarray(algorithm.act(state.nets.actor, np.ones((1, 1), np.float32)))[0, 0])


def test_m2td3_learns_the_max_min_action():
    assert abs(_maximin_probe("m2td3") - 0.5) < 0.08


def test_dr_learns_the_average_case_action_instead():
    assert abs(_maximin_probe("dr") - 0.25) < 0.1
