"""Each M2TD3 mechanism against values computed by hand on tiny inputs (seed Alg. 3-4, App. B-C)."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import SMALL, SPEC_1D, SPEC_2D, linear_critic, make_batch

from m2td3.algorithms import Hyperparameters, preset_hyperparameters
from m2td3.algorithms import m2td3 as candidates
from m2td3.algorithms.base import LearnerState, omega_std_fraction
from m2td3.algorithms.td3 import (
    init_networks,
    initial_state,
    make_learner,
    policy,
    smoothed_action,
    smoothed_omega,
    target_omega_std,
)


def _candidates(spec, omegas, probs=None, worst=0, **hp):
    learner = make_learner(spec, Hyperparameters(**{**SMALL, **hp}), 1000, critic_takes_omega=True)
    cand = candidates.init_candidates(learner, jax.random.PRNGKey(0))
    n = len(omegas)
    probs = np.full(n, 1.0 / n) if probs is None else np.asarray(probs)
    cand = cand.replace(
        logits=candidates.candidate_logits(learner, jnp.asarray(omegas, jnp.float32)),
        probs=jnp.asarray(probs, jnp.float32),
        worst=jnp.asarray(worst, jnp.int32),
    )
    return learner, cand


def _omega(learner, cand):
    return np.asarray(candidates.candidate_omega(learner, cand.logits))


def _refresh(learner, cand, key, last_episode_length):
    return candidates.refresh_and_update_frequencies(
        learner, cand, jax.random.PRNGKey(key), jnp.int32(last_episode_length)
    )


def test_candidates_are_a_sigmoid_of_free_parameters_and_stay_in_omega():
    learner, cand = _candidates(SPEC_1D, [[0.5], [2.5], [4.0], [0.01], [4.99]])
    np.testing.assert_allclose(_omega(learner, cand)[:, 0], [0.5, 2.5, 4.0, 0.01, 4.99], atol=1e-5)
    extremes = np.asarray(candidates.candidate_omega(learner, jnp.array([[-50.0], [50.0]])))
    np.testing.assert_allclose(extremes, [[0], [5]], atol=1e-6)


def test_refresh_by_l1_distance_is_sequential_over_k():
    """ω̂_0 and ω̂_1 are 0.05 apart (≤ d_thre = 0.1): k = 0 is refreshed first, and k = 1 is then
    compared with the new ω̂_0, so it survives (Alg. 4 line 7 run as a loop)."""
    omegas = [[0.5], [0.55], [2.0], [3.0], [4.5]]
    learner, cand = _candidates(SPEC_1D, omegas, worst=4)
    out = _refresh(learner, cand, 3, 1000)
    new = _omega(learner, out)[:, 0]
    assert abs(new[0] - 0.5) > 1e-3  # redrawn
    assert np.all(np.abs(new[0] - np.array([0.55, 2.0, 3.0, 4.5])) > 0.1)  # key chosen so
    np.testing.assert_allclose(new[1:], [0.55, 2.0, 3.0, 4.5], atol=1e-5)
    # p: refreshed -> 1/N; others -> (1 - 1/T) p + 1/T 1{k = k'}; then normalised.
    rate = 1 / 1000
    expected = np.array(
        [0.2, 0.2 * (1 - rate), 0.2 * (1 - rate), 0.2 * (1 - rate), 0.2 * (1 - rate) + rate]
    )
    np.testing.assert_allclose(np.asarray(out.probs), expected / expected.sum(), rtol=1e-5)


def test_refresh_distance_is_l1_not_euclidean():
    # L1 0.09 (refresh) vs L1 0.11 with Euclidean 0.078 (no refresh).
    far = [[4.0, 4.0], [0.5, 4.0], [4.0, 0.5]]
    for second, refreshed in (([1.04, 1.05], True), ([1.06, 1.05], False)):
        learner, cand = _candidates(SPEC_2D, [[1.0, 1.0], second, *far], worst=2)
        out = _refresh(learner, cand, 1, 1000)
        moved = not np.allclose(_omega(learner, out)[0], [1.0, 1.0], atol=1e-4)
        assert moved == refreshed


def test_refresh_by_probability_threshold():
    omegas = [[0.5], [1.5], [2.5], [3.5], [4.5]]
    probs = [0.04, 0.24, 0.24, 0.24, 0.24]
    learner, cand = _candidates(SPEC_1D, omegas, probs=probs, worst=1)
    out = _refresh(learner, cand, 0, 100)
    new = _omega(learner, out)[:, 0]
    assert abs(new[0] - 0.5) > 1e-3
    np.testing.assert_allclose(new[1:], [1.5, 2.5, 3.5, 4.5], atol=1e-5)
    expected = np.array([0.2, 0.24 * 0.99 + 0.01, 0.24 * 0.99, 0.24 * 0.99, 0.24 * 0.99])
    np.testing.assert_allclose(np.asarray(out.probs), expected / expected.sum(), rtol=1e-5)


def test_refreshed_candidate_gets_a_fresh_optimiser_state():
    learner, cand = _candidates(
        SPEC_1D, [[0.5], [1.5], [2.5], [3.5], [4.5]], probs=[0.01, 0.2475, 0.2475, 0.2475, 0.2475]
    )
    used = jax.tree.map(lambda leaf: leaf + 1, cand.opt)  # as if every candidate had stepped
    out = _refresh(learner, cand.replace(opt=used), 0, 1000)
    for fresh, old in zip(jax.tree.leaves(out.opt), jax.tree.leaves(used)):
        fresh, old = np.asarray(fresh), np.asarray(old)
        assert np.all(fresh[0] == 0)  # Adam count, mu, nu reset
        np.testing.assert_array_equal(fresh[1:], old[1:])


def test_probability_update_uses_momentum_one_over_last_episode_length():
    """T_last = 4, k' = 2, uniform p, no refresh: p ← 0.75 p + 0.25·1{k = 2}, normalised."""
    omegas = [[0.5], [1.5], [2.5], [3.5], [4.5]]
    learner, cand = _candidates(SPEC_1D, omegas, worst=2)
    out = _refresh(learner, cand, 0, 4)
    raw = np.array([0.15, 0.15, 0.4, 0.15, 0.15])
    np.testing.assert_allclose(np.asarray(out.probs), raw / raw.sum(), rtol=1e-6)
    np.testing.assert_allclose(_omega(learner, out)[:, 0], [0.5, 1.5, 2.5, 3.5, 4.5], atol=1e-5)


def test_official_code_refresh_at_episode_start_and_mean_probability():
    """Official code: the first of each close pair is re-drawn and gets the mean of the other
    probabilities; candidates with p < p_thre are then re-drawn the same way."""
    hp = preset_hyperparameters("official-code", "m2td3").replace(**SMALL)
    learner = make_learner(SPEC_1D, hp, 1000, critic_takes_omega=True)
    cand = candidates.init_candidates(learner, jax.random.PRNGKey(0)).replace(
        logits=candidates.candidate_logits(
            learner, jnp.array([[0.5], [0.55], [2.0], [3.0], [4.5]])
        ),
        probs=jnp.array([0.3, 0.3, 0.2, 0.17, 0.03]),
    )
    state = LearnerState(None, cand, jax.random.PRNGKey(5), jnp.zeros(()), jnp.zeros(()))
    out = candidates.refresh_at_episode_start(learner, state).candidates
    new = _omega(learner, out)[:, 0]
    assert abs(new[0] - 0.5) > 1e-3 and abs(new[4] - 4.5) > 1e-3
    np.testing.assert_allclose(new[1:4], [0.55, 2.0, 3.0], atol=1e-5)
    p0 = (0.3 + 0.2 + 0.17 + 0.03) / 4  # mean of the others
    p4 = (p0 + 0.3 + 0.2 + 0.17) / 4
    raw = np.array([p0, 0.3, 0.2, 0.17, p4])
    np.testing.assert_allclose(np.asarray(out.probs), raw / raw.sum(), rtol=1e-5)


def test_mixture_sampler_projects_onto_omega():
    learner, cand = _candidates(
        SPEC_1D, [[1.0], [4.9], [2.0], [3.0], [0.2]], probs=[0.0, 1.0, 0.0, 0.0, 0.0]
    )
    state = LearnerState(None, cand, jax.random.PRNGKey(0), jnp.zeros(()), jnp.zeros(()))
    rng = np.random.default_rng(0)
    # Step 11 > T_rand = 10: N(4.9, Σ_ω) with Σ_ω ≈ 0.5 · 5 = 2.5, projected onto [0, 5].
    draws = np.array([candidates.episode_omega(learner, state, rng, 11)[0] for _ in range(4000)])
    assert draws.min() >= 0.0 and draws.max() <= 5.0
    at_upper = np.mean(draws == 5.0)
    assert 0.44 < at_upper < 0.53  # P(N(4.9, 2.5) > 5) = 0.484
    assert 0.01 < np.mean(draws == 0.0) < 0.05  # P(N(4.9, 2.5) < 0) = 0.025
    # Before T_rand: uniform on Ω.
    early = np.array([candidates.episode_omega(learner, state, rng, 10)[0] for _ in range(4000)])
    assert abs(early.mean() - 2.5) < 0.1 and np.all((early > 0) & (early < 5))


def test_mixture_sampler_follows_the_probabilities():
    learner, cand = _candidates(
        SPEC_1D,
        [[1.0], [4.0], [2.0], [3.0], [0.5]],
        probs=[0.7, 0.3, 0, 0, 0],
        omega_std_start=1e-4,
        omega_std_end=1e-4,
    )
    state = LearnerState(None, cand, jax.random.PRNGKey(0), jnp.zeros(()), jnp.zeros(()))
    rng = np.random.default_rng(1)
    draws = np.array([candidates.episode_omega(learner, state, rng, 100)[0] for _ in range(3000)])
    near_one = np.abs(draws - 1.0) < 0.01
    near_four = np.abs(draws - 4.0) < 0.01
    assert np.all(near_one | near_four)
    assert abs(near_one.mean() - 0.7) < 0.03


@pytest.mark.parametrize(
    ("preset", "algorithm", "expected"),
    [
        # paper: 0.5 → 0.05 linearly over the first half of the run from step 0, then constant.
        ("paper", "m2td3", [0.5, 0.41, 0.185, 0.05, 0.05]),
        ("paper", "soft-m2td3", [0.5, 0.41, 0.185, 0.05, 0.05]),
        # official code: M2TD3 never decays; SoftM2TD3 decays over half of the run counted from
        # T_rand = 100 (D2): 0.5 until step 100, 0.05 from step 600 on.
        ("official-code", "m2td3", [0.5, 0.5, 0.5, 0.5, 0.5]),
        ("official-code", "soft-m2td3", [0.5, 0.5, 0.275, 0.05, 0.05]),
    ],
)
def test_omega_noise_schedule(preset, algorithm, expected):
    hp = preset_hyperparameters(preset, algorithm).replace(start_steps=100)
    got = [float(omega_std_fraction(hp, step, 1000)) for step in (0, 100, 350, 600, 1000)]
    np.testing.assert_allclose(got, expected, rtol=1e-6)


def test_target_omega_std_tracks_the_schedule_or_is_constant():
    paper = make_learner(SPEC_1D, Hyperparameters(**SMALL), 1000, critic_takes_omega=True)
    np.testing.assert_allclose(np.asarray(target_omega_std(paper, jnp.int32(0))), [5.0])  # 2·0.5·5
    np.testing.assert_allclose(
        np.asarray(target_omega_std(paper, jnp.int32(500))), [0.5], rtol=1e-6
    )
    hp = preset_hyperparameters("official-code", "m2td3").replace(**SMALL)
    official = make_learner(SPEC_1D, hp, 1000, critic_takes_omega=True)
    np.testing.assert_allclose(np.asarray(target_omega_std(official, jnp.int32(900))), [0.5])


def test_target_smoothing_noise_is_clipped_for_actions_and_omega():
    hp = Hyperparameters(**SMALL, target_action_noise=100.0, target_omega_std=100.0)
    learner = make_learner(SPEC_1D, hp, 1000, critic_takes_omega=True)
    nets = init_networks(learner, jax.random.PRNGKey(0))
    batch = make_batch(4000, SPEC_1D, 2.0)
    k_action, k_omega = jax.random.split(jax.random.PRNGKey(1))  # as the update splits its key
    next_action = smoothed_action(learner, nets.actor_target, batch.next_obs, k_action)
    next_omega = smoothed_omega(learner, batch.omega, k_omega, 0)
    mean = np.asarray(policy(learner, nets.actor_target, batch.next_obs))
    shift = np.asarray(next_action) - mean
    unclipped = np.abs(np.asarray(next_action)) < 1.0
    # ±0.25·len_A = ±0.5·max_action, then clipped to A (a draw of N(0, 100) rarely is < 0.5).
    assert np.all(np.abs(shift[unclipped]) <= 0.5 + 1e-6)
    assert np.mean(np.isclose(np.abs(shift[unclipped]), 0.5, atol=1e-6)) > 0.99
    assert np.all(np.abs(np.asarray(next_action)) <= 1.0)
    # ω: ±0.25·len = ±1.25 around 2.0, inside Ω = [0, 5].
    deviation = np.abs(np.asarray(next_omega) - 2.0)
    assert np.all(deviation <= 1.25 + 1e-6) and np.mean(np.isclose(deviation, 1.25)) > 0.99


@pytest.mark.parametrize("soft", [False, True])
def test_maximin_step_directions_on_a_fixed_critic(soft):
    """With Q = a − ω the worst candidate is the largest ω̂; the policy's objective rises and the
    chosen candidate's falls (simultaneous ascent/descent, Alg. 4 lines 2-4)."""
    learner, cand = _candidates(
        SPEC_1D,
        [[1.0], [3.0], [2.0], [0.5], [4.0]],
        probs=[0.1, 0.2, 0.3, 0.1, 0.3],
        distance_threshold=0.0,
        probability_threshold=0.0,
        lr_actor=1e-2,
        lr_omega=1e-2,
    )
    nets = init_networks(learner, jax.random.PRNGKey(0))
    nets = nets.replace(critic=linear_critic(learner, 2))
    batch = make_batch(64, SPEC_1D, 1.0)

    def objective(actor, logits):
        return np.asarray(
            candidates.candidate_means(learner, nets.critic, actor, logits, batch.obs)
        )

    before = objective(nets.actor, cand.logits)
    mean_action = float(np.mean(np.asarray(policy(learner, nets.actor, batch.obs))))
    np.testing.assert_allclose(before, mean_action - np.array([1.0, 3.0, 2.0, 0.5, 4.0]), atol=1e-5)
    state = initial_state(nets, jax.random.PRNGKey(1), candidates=cand)
    learned = candidates.delayed_update(
        learner, soft, state, batch, jax.random.PRNGKey(0), jnp.int32(1000)
    )
    actor, out, actor_loss = learned.nets.actor, learned.candidates, learned.actor_loss
    assert int(out.worst) == 4  # argmin_k mean Q = the largest ω̂
    np.testing.assert_allclose(np.asarray(out.objective), before, atol=1e-6)
    expected_loss = -np.dot([0.1, 0.2, 0.3, 0.1, 0.3], before) if soft else -before.min()
    np.testing.assert_allclose(float(actor_loss), expected_loss, rtol=1e-5)
    assert objective(actor, cand.logits)[4] > before[4]  # θ ascends
    assert objective(nets.actor, out.logits)[4] < before[4]  # ω̂_k' descends
    np.testing.assert_array_equal(np.asarray(out.logits)[:4], np.asarray(cand.logits)[:4])
    # Only k' stepped its own Adam.
    counts = np.asarray(jax.tree.leaves(out.opt)[0])
    np.testing.assert_array_equal(counts, [0, 0, 0, 0, 1])
