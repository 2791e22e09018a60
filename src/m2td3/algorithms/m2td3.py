"""M2TD3, SoftM2TD3 and M2-DDPG (seed Algorithms 2-4, Appendix B).

The critic is Q(s, a, ω). N candidates ω̂_k are kept; each actor update picks the worst one
k' = argmin_k mean_i Q_φ1(s_i, μ_θ(s_i), ω̂_k), ascends θ and descends ω̂_k' on that same mean
(Alg. 4 lines 2-4), then refreshes candidates and updates their worst-case frequencies p_k
(lines 6-15). Episodes draw ω from the mixture Π_Ω(Σ_k p_k N(ω̂_k, Σ_ω)) (eq. 9).

One update reads top to bottom in :func:`update` and the :func:`delayed_update` it runs every
``policy_delay`` steps; the TD3 pieces they name are in td3.py. "Alg. 2 line 22" is line 22 of
the seed's Algorithm 2 (Appendix A; in the seed's text Algorithm 2 is at lines 7-28, Algorithm 3
at 38-46, Algorithm 4 at 51-66). Where the ``official-code`` preset differs, the hyperparameter
that says so is tested where it acts.
"""

from __future__ import annotations

from functools import partial
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
import optax

from m2td3.algorithms.base import (
    Algorithm,
    Batch,
    Candidates,
    EnvSpec,
    Hyperparameters,
    LearnerState,
    omega_std_fraction,
)
from m2td3.algorithms.td3 import (
    Learner,
    adam_step,
    algorithm_record,
    critic_step,
    init_networks,
    initial_state,
    make_learner,
    no_delayed_update,
    policy,
    polyak,
    q1,
    smoothed_action,
    smoothed_omega,
)


# -- one update -----------------------------------------------------------------------------------
def update(
    learner: Learner,
    soft: bool,
    state: LearnerState,
    rows: jax.Array,
    step: jax.Array,
    last_episode_length: jax.Array,
) -> tuple[LearnerState, dict[str, jax.Array]]:
    """The learning of one environment step t (Alg. 2 lines 22-27); ``soft``: SoftM2TD3."""
    hp = learner.hp
    batch = Batch.from_rows(rows, learner.spec)  # Alg. 2 line 22: the mini-batch
    key, k_critic, k_refresh = jax.random.split(state.key, 3)

    # Alg. 3 (Alg. 2 line 23): both critics towards y = r + γ(1 - h) min_j Q_φ'j(s', ã, ω̃').
    k_action, k_omega = jax.random.split(k_critic)
    next_action = smoothed_action(learner, state.nets.actor_target, batch.next_obs, k_action)
    next_omega = smoothed_omega(learner, batch.omega, k_omega, step)  # Alg. 3 line 3
    nets, critic_loss = critic_step(learner, state.nets, batch, next_action, next_omega)
    state = state.replace(nets=nets, key=key, critic_loss=critic_loss)

    # Alg. 2 lines 24-27: Alg. 4 and the target networks every T_freq = policy_delay steps.
    state = jax.lax.cond(
        step % hp.policy_delay == 0,
        partial(delayed_update, learner, soft),
        no_delayed_update,
        state,
        batch,
        k_refresh,
        last_episode_length,
    )
    cand = state.worst_case_candidates
    return state, {
        "critic_loss": state.critic_loss,
        "actor_loss": state.actor_loss,
        "worst_candidate": cand.worst,
        "candidate_omega": candidate_omega(learner, cand.logits),
        "candidate_prob": cand.probs,
    }


def delayed_update(
    learner: Learner,
    soft: bool,
    state: LearnerState,
    batch: Batch,
    key: jax.Array,
    last_episode_length: jax.Array,
) -> LearnerState:
    """Alg. 4 (the max-min step, the refresh, the frequencies), then the targets (Alg. 2 line 26).

    J(θ, ω̂) = mean_i Q_φ1(s_i, μ_θ(s_i), ω̂) on the mini-batch."""
    hp, nets, cand = learner.hp, state.nets, state.worst_case_candidates
    n = hp.n_candidates
    # Alg. 4 line 2: k' = argmin_k J(θ, ω̂_k).
    means = jax.lax.stop_gradient(
        candidate_means(learner, nets.critic, nets.actor, cand.logits, batch.obs)
    )
    worst = jnp.argmin(means).astype(jnp.int32)
    if hp.worst_ties_to_last:  # official code (m2td3.py 403, `>=` over k): the last of equal means
        worst = (n - 1 - jnp.argmin(means[::-1])).astype(jnp.int32)

    def worst_mean(theta: jax.Array, logits: jax.Array) -> jax.Array:  # J(θ, ω̂_k')
        action = policy(learner, theta, batch.obs)
        omega = jnp.broadcast_to(candidate_omega(learner, logits[worst]), batch.omega.shape)
        return jnp.mean(q1(learner, nets.critic, batch.obs, action, omega))

    # Alg. 4 lines 3-4: θ ascends and ω̂_k' descends J(θ, ω̂_k'), simultaneously.
    if soft:
        # Appendix B, eq. (8): θ ascends Σ_k p_k J(θ, ω̂_k) instead; ω̂_k' still descends the
        # worst candidate's mean, so only its ω-gradient is taken from it.
        grad_logits = jax.grad(worst_mean, argnums=1)(nets.actor, cand.logits)
        objective, grad_theta = jax.value_and_grad(
            lambda theta: jnp.dot(
                cand.probs, candidate_means(learner, nets.critic, theta, cand.logits, batch.obs)
            )
        )(nets.actor)
    else:
        objective, (grad_theta, grad_logits) = jax.value_and_grad(worst_mean, argnums=(0, 1))(
            nets.actor, cand.logits
        )
    actor, actor_opt = adam_step(hp.lr_actor, nets.actor, -grad_theta, nets.actor_opt)
    updates, opt = jax.vmap(optax.adam(hp.lr_omega).update)(grad_logits, cand.opt, cand.logits)
    only_worst = jnp.arange(n) == worst  # every candidate has its own Adam; only k' steps
    cand = cand.replace(
        logits=select_rows(only_worst, optax.apply_updates(cand.logits, updates), cand.logits),
        opt=select_rows(only_worst, opt, cand.opt),
        worst=worst,
        objective=means,
    )

    # Alg. 4 lines 5-15: the refresh and the frequencies p_k.
    if hp.refresh_at == "actor_update":
        cand = refresh_and_update_frequencies(learner, cand, key, last_episode_length)
    else:  # official code: only the frequencies here; the refresh at each episode start
        cand = update_frequencies(learner, cand, last_episode_length)

    nets = polyak(nets.replace(actor=actor, actor_opt=actor_opt), hp.tau)  # Alg. 2 line 26
    return state.replace(nets=nets, candidates=cand, actor_loss=-objective)


# -- the candidates ω̂_k --------------------------------------------------------------------------
def candidate_omega(learner: Learner, logits: jax.Array) -> jax.Array:
    """ω̂ = l + (u - l)·sigmoid(w): a candidate can never leave Ω."""
    return learner.omega_low + learner.omega_length * jax.nn.sigmoid(logits)


def candidate_logits(learner: Learner, omega: jax.Array) -> jax.Array:
    fraction = jnp.clip((omega - learner.omega_low) / learner.omega_length, 1e-6, 1.0 - 1e-6)
    return jnp.log(fraction) - jnp.log1p(-fraction)


def candidate_means(
    learner: Learner, critic: jax.Array, theta: jax.Array, logits: jax.Array, obs: jax.Array
) -> jax.Array:
    """J(θ, ω̂_k) = mean_i Q_φ1(s_i, μ_θ(s_i), ω̂_k) for every k: shape (N,)."""
    action = policy(learner, theta, obs)
    omega = candidate_omega(learner, logits)
    shape = (logits.shape[0], obs.shape[0])
    q = q1(
        learner,
        critic,
        jnp.broadcast_to(obs, (*shape, obs.shape[-1])),
        jnp.broadcast_to(action, (*shape, action.shape[-1])),
        jnp.broadcast_to(omega[:, None, :], (*shape, omega.shape[-1])),
    )
    return q.mean(axis=-1)


def select_rows(mask: jax.Array, new: Any, old: Any) -> Any:
    """Per-candidate select on pytrees with a leading axis N."""

    def pick(n: jax.Array, o: jax.Array) -> jax.Array:
        return jnp.where(mask.reshape((-1,) + (1,) * (n.ndim - 1)), n, o)

    return jax.tree.map(pick, new, old)


def fresh_candidates(learner: Learner, key: jax.Array) -> tuple[jax.Array, optax.OptState]:
    """N candidates drawn from U(Ω), each with a fresh Adam state (Alg. 2 line 2)."""
    hp = learner.hp
    omega = jax.random.uniform(
        key,
        (hp.n_candidates, learner.spec.omega_dim),
        minval=learner.omega_low,
        maxval=learner.omega_high,
    )
    logits = candidate_logits(learner, omega)
    if hp.candidate_odds_floor:  # official code: log(max(odds, 1e-5))
        logits = jnp.maximum(logits, jnp.log(jnp.float32(1e-5)))
    return logits, jax.vmap(optax.adam(hp.lr_omega).init)(logits)


def init_candidates(learner: Learner, key: jax.Array) -> Candidates:
    """ω̂_k ~ U(Ω) and p_k = 1/N (Alg. 2 lines 2 and 5)."""
    n = learner.hp.n_candidates
    logits, opt = fresh_candidates(learner, key)
    return Candidates(
        logits=logits,
        opt=opt,
        probs=jnp.full((n,), 1.0 / n, jnp.float32),
        worst=jnp.zeros((), jnp.int32),
        objective=jnp.zeros((n,), jnp.float32),
    )


def init(learner: Learner, key: jax.Array) -> LearnerState:
    k_nets, k_candidates, k_state = jax.random.split(key, 3)
    candidates = init_candidates(learner, k_candidates)
    return initial_state(init_networks(learner, k_nets), k_state, candidates=candidates)


def redraw(
    learner: Learner, cand: Candidates, k: jax.Array, do: jax.Array, key: jax.Array
) -> Candidates:
    """When ``do``: ω̂_k ~ U(Ω) with a fresh Adam state, and its p_k reset (Alg. 4 lines 7-10)."""
    hp = learner.hp
    logits, opt = fresh_candidates(learner, key)
    mask = (jnp.arange(hp.n_candidates) == k) & do
    if hp.refreshed_probability == "uniform":  # Alg. 4 line 10
        refreshed = jnp.asarray(1.0 / hp.n_candidates, jnp.float32)
    else:  # official code: the mean of the other probabilities
        refreshed = (cand.probs.sum() - cand.probs[k]) / (hp.n_candidates - 1)
    return cand.replace(
        logits=select_rows(mask, logits, cand.logits),
        opt=select_rows(mask, opt, cand.opt),
        probs=jnp.where(mask, refreshed, cand.probs),
    )


def refresh_and_update_frequencies(
    learner: Learner, cand: Candidates, key: jax.Array, last_episode_length: jax.Array
) -> Candidates:
    """Alg. 4 lines 6-15, sequentially over k as written: a refresh of ω̂_k is seen by the
    distance test of every later k."""
    hp = learner.hp
    rate = 1.0 / jnp.asarray(last_episode_length, jnp.float32)  # the momentum 1/T_last
    keys = jax.random.split(key, hp.n_candidates)

    def lines_7_to_13(k: jax.Array, cand: Candidates) -> Candidates:
        omega = candidate_omega(learner, cand.logits)
        distance = jnp.abs(omega - omega[k]).sum(axis=-1)  # d_ω: L1 (Appendix C)
        others = jnp.arange(hp.n_candidates) != k
        close = jnp.any((distance <= hp.distance_threshold) & others)  # line 7
        rare = cand.probs[k] <= hp.probability_threshold  # line 8
        momentum = (1.0 - rate) * cand.probs[k] + rate * (k == cand.worst)  # line 12
        cand = cand.replace(probs=cand.probs.at[k].set(momentum))
        return redraw(learner, cand, k, close | rare, keys[k])  # lines 7-10

    cand = jax.lax.fori_loop(0, hp.n_candidates, lines_7_to_13, cand)
    return cand.replace(probs=cand.probs / cand.probs.sum())  # line 15


def update_frequencies(
    learner: Learner, cand: Candidates, last_episode_length: jax.Array
) -> Candidates:
    """The official code's actor update: only the frequency EMA (refresh at episode start)."""
    rate = 1.0 / jnp.asarray(last_episode_length, jnp.float32)
    onehot = jax.nn.one_hot(cand.worst, learner.hp.n_candidates, dtype=jnp.float32)
    return cand.replace(probs=(1.0 - rate) * cand.probs + rate * onehot)


def refresh_at_episode_start(learner: Learner, state: LearnerState) -> LearnerState:
    """The official code's refresh (in get_omega): first the first member of every pair
    closer than d_thre, then every candidate with p_k < p_thre; then normalise p."""
    hp = learner.hp
    n = hp.n_candidates
    key, k_dist, k_prob = jax.random.split(state.key, 3)
    cand = state.worst_case_candidates
    omega = candidate_omega(learner, cand.logits)
    distance = jnp.abs(omega[:, None, :] - omega[None, :, :]).sum(axis=-1)
    upper = jnp.triu(jnp.ones((n, n), bool), k=1)
    close = jnp.any((distance <= hp.distance_threshold) & upper, axis=1)
    keys = jax.random.split(k_dist, n)
    cand = jax.lax.fori_loop(0, n, lambda k, c: redraw(learner, c, k, close[k], keys[k]), cand)
    rare = cand.probs < hp.probability_threshold
    keys = jax.random.split(k_prob, n)
    cand = jax.lax.fori_loop(0, n, lambda k, c: redraw(learner, c, k, rare[k], keys[k]), cand)
    cand = cand.replace(probs=cand.probs / cand.probs.sum())
    return state.replace(candidates=cand, key=key)


# -- the episode's ω (host side) ------------------------------------------------------------------
def episode_omega(
    learner: Learner, state: LearnerState, rng: np.random.Generator, step: int
) -> np.ndarray:
    """Eq. (9): U(Ω) for t ≤ T_rand, else the projected Gaussian mixture around ω̂."""
    hp, spec = learner.hp, learner.spec
    low, high = np.asarray(spec.omega_low), np.asarray(spec.omega_high)
    if step <= hp.start_steps:
        return rng.uniform(low, high)
    cand = state.worst_case_candidates
    logits, probs = jax.device_get((cand.logits, cand.probs))
    # ω̂ in float64 on the host, not candidate_omega (float32, l + len·sigmoid): that would
    # round every episode's ω differently and so change every run's results bit for bit.
    omega_hat = low + (high - low) / (1.0 + np.exp(-np.asarray(logits, np.float64)))
    probs = np.asarray(probs, np.float64)
    k = rng.choice(hp.n_candidates, p=probs / probs.sum())
    std = float(omega_std_fraction(hp, step, learner.total_steps)) * (high - low)
    return np.clip(omega_hat[k] + rng.normal(0.0, std), low, high)


def omega_hat(learner: Learner, state: LearnerState) -> np.ndarray:
    return np.asarray(candidate_omega(learner, state.worst_case_candidates.logits))


# -- the Algorithm records ------------------------------------------------------------------------
def make_m2td3_family(
    name: str, soft: bool, spec: EnvSpec, hp: Hyperparameters, total_steps: int
) -> Algorithm:
    learner = make_learner(spec, hp, total_steps, critic_takes_omega=True)
    official_refresh = hp.refresh_at == "episode_start"
    return algorithm_record(
        name,
        learner,
        init=partial(init, learner),
        update=partial(update, learner, soft),
        episode_omega=partial(episode_omega, learner),
        on_episode_start=partial(refresh_at_episode_start, learner) if official_refresh else None,
        omega_hat=partial(omega_hat, learner),
    )


def make_m2td3(spec: EnvSpec, hp: Hyperparameters, total_steps: int) -> Algorithm:
    return make_m2td3_family("m2td3", False, spec, hp, total_steps)


def make_soft_m2td3(spec: EnvSpec, hp: Hyperparameters, total_steps: int) -> Algorithm:
    return make_m2td3_family("soft-m2td3", True, spec, hp, total_steps)


def make_m2ddpg(spec: EnvSpec, hp: Hyperparameters, total_steps: int) -> Algorithm:
    """M2-DDPG: M2TD3's candidates, refresh, frequencies and sampler on a DDPG learner (its
    defaults, presets.DDPG: one critic, no target smoothing, no delayed update)."""
    return make_m2td3_family("m2ddpg", False, spec, hp, total_steps)
