"""M2-DDPG and M3DDPG: their distinguishing mechanisms on tiny inputs, and probe learning."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from helpers import (
    SMALL,
    SPEC_1D,
    fit,
    linear_critic,
    make_batch,
    maximin_probe_action,
    transition_rows,
)

from m2td3.algorithms import EnvSpec, make_algorithm, preset_hyperparameters
from m2td3.algorithms.m3ddpg import adversarial_omega
from m2td3.algorithms.td3 import (
    init_networks,
    make_learner,
    policy,
    q1,
    smoothed_action,
    smoothed_omega,
)


def test_m2ddpg_has_one_critic_no_smoothing_and_no_delay():
    hp = preset_hyperparameters("paper", "m2ddpg").replace(**SMALL)
    assert (hp.n_critics, hp.policy_delay, hp.target_action_noise) == (1, 1, 0.0)
    algorithm = make_algorithm("m2ddpg", SPEC_1D, hp, 1000)
    state = algorithm.init(jax.random.PRNGKey(0))
    assert state.nets.critic.shape[0] == 1
    learner = make_learner(SPEC_1D, hp, 1000, critic_takes_omega=True)
    nets = init_networks(learner, jax.random.PRNGKey(0))
    batch = make_batch(256, SPEC_1D, 2.0)
    k_action, k_omega = jax.random.split(jax.random.PRNGKey(1))  # as the update splits its key
    next_action = smoothed_action(learner, nets.actor_target, batch.next_obs, k_action)
    next_omega = smoothed_omega(learner, batch.omega, k_omega, 10)
    np.testing.assert_array_equal(
        np.asarray(next_action), np.asarray(policy(learner, nets.actor_target, batch.next_obs))
    )
    np.testing.assert_array_equal(np.asarray(next_omega), np.asarray(batch.omega))
    rows = np.random.default_rng(0).uniform(0, 1, (100, 2 + 1 + 1 + 2 + 1 + 1)).astype(np.float32)
    for t in (1, 2, 3):  # the actor moves at every step, odd ones included
        before = np.asarray(state.nets.actor).copy()
        state, _ = algorithm.update(state, rows, np.int32(t), np.int32(1000))
        assert not np.array_equal(before, np.asarray(state.nets.actor))


def test_m3ddpg_adversarial_omega_lowers_the_target_q():
    """With Q = a − ω the normalised descent step on ω is +ε·len, clipped to Ω."""
    hp = preset_hyperparameters("paper", "m3ddpg").replace(**SMALL, adversary_step=0.1)
    learner = make_learner(SPEC_1D, hp, 1000, critic_takes_omega=True)
    critic = linear_critic(learner, 2)[:1]
    obs = jnp.zeros((4, 2))
    action = jnp.zeros((4, 1))
    omega = jnp.array([[0.1], [2.0], [4.7], [5.0]])
    worse = adversarial_omega(learner, critic, obs, action, omega)
    np.testing.assert_allclose(np.asarray(worse)[:, 0], [0.6, 2.5, 5.0, 5.0], atol=1e-6)
    q_before = np.asarray(q1(learner, critic, obs, action, omega))
    q_after = np.asarray(q1(learner, critic, obs, action, worse))
    assert np.all(q_after <= q_before) and np.all(q_after[:3] < q_before[:3])


def test_m3ddpg_learns_the_bandit_optimum():
    spec = EnvSpec(2, 1, 1.0, np.array([0.0]), np.array([1.0]), np.array([0.5]))
    rng = np.random.default_rng(0)
    n = 5000
    obs = np.ones((n, 2))
    action = rng.uniform(-1, 1, size=(n, 1))
    rows = transition_rows(
        spec,
        obs,
        action,
        -((action[:, 0] - 0.3) ** 2),
        obs,
        np.ones(n),
        rng.uniform(0, 1, size=(n, 1)),
    )
    hp = preset_hyperparameters("paper", "m3ddpg").replace(
        hidden=(32, 32), lr_actor=1e-3, lr_critic=1e-3, start_steps=0
    )
    algorithm = make_algorithm("m3ddpg", spec, hp, 10_000)
    state = fit(algorithm, rows, 1500)
    mu = np.asarray(algorithm.act(state.nets.actor, np.ones((8, 2), np.float32)))
    assert np.abs(mu - 0.3).max() < 0.05


def test_m2ddpg_learns_the_max_min_action():
    assert abs(maximin_probe_action("m2ddpg") - 0.5) < 0.1
