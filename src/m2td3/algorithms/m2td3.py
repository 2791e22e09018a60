"""M2TD3 and SoftM2TD3 (seed Algorithms 2-4, Appendix B).

The critic is Q(s, a, ω). N candidates ω̂_k are kept; each actor update picks the worst one
k' = argmin_k mean_i Q_φ1(s_i, μ_θ(s_i), ω̂_k), ascends θ and descends ω̂_k' on that same mean
(Alg. 4 lines 2-4), then refreshes candidates and updates their worst-case frequencies p_k
(lines 6-15). Episodes draw ω from the mixture Π_Ω(Σ_k p_k N(ω̂_k, Σ_ω)) (eq. 9).
"""

from __future__ import annotations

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
    Networks,
    omega_std_fraction,
)
from m2td3.algorithms.learner import Parts, assemble


def _select_rows(mask: jax.Array, new, old):
    """Per-candidate select on pytrees with a leading axis N."""

    def pick(n, o):
        return jnp.where(mask.reshape((-1,) + (1,) * (n.ndim - 1)), n, o)

    return jax.tree.map(pick, new, old)


class CandidateSet:
    """The candidates' maths: init, max-min step, refresh, frequency update, sampler."""

    def __init__(self, parts: Parts, soft: bool):
        self.parts, self.hp, self.soft = parts, parts.hp, soft
        self.n = parts.hp.n_candidates
        self.tx = optax.adam(parts.hp.lr_omega)

    # -- initialisation and refresh ----------------------------------------------------------
    def fresh(self, key: jax.Array) -> tuple[jax.Array, optax.OptState]:
        """N candidates drawn from U(Ω), each with a fresh Adam state (Alg. 2 line 2)."""
        omega = jax.random.uniform(
            key,
            (self.n, self.parts.spec.omega_dim),
            minval=self.parts.omega_low,
            maxval=self.parts.omega_high,
        )
        logits = self.parts.to_logits(omega)
        if self.hp.candidate_odds_floor:  # official code: log(max(odds, 1e-5))
            logits = jnp.maximum(logits, jnp.log(jnp.float32(1e-5)))
        return logits, jax.vmap(self.tx.init)(logits)

    def init(self, key: jax.Array) -> Candidates:
        logits, opt = self.fresh(key)
        return Candidates(
            logits=logits,
            opt=opt,
            probs=jnp.full((self.n,), 1.0 / self.n, jnp.float32),
            worst=jnp.zeros((), jnp.int32),
            objective=jnp.zeros((self.n,), jnp.float32),
        )

    def refreshed_probability(self, probs: jax.Array, k: jax.Array) -> jax.Array:
        if self.hp.refreshed_probability == "uniform":  # Alg. 4 line 10
            return jnp.asarray(1.0 / self.n, jnp.float32)
        return (probs.sum() - probs[k]) / (self.n - 1)  # official code: mean of the others

    def _refresh(self, cand: Candidates, k: jax.Array, do: jax.Array, key: jax.Array) -> Candidates:
        """Re-draw ω̂_k ~ U(Ω) with a fresh optimiser state when ``do``."""
        logits, opt = self.fresh(key)
        mask = (jnp.arange(self.n) == k) & do
        probs = jnp.where(mask, self.refreshed_probability(cand.probs, k), cand.probs)
        return cand.replace(
            logits=_select_rows(mask, logits, cand.logits),
            opt=_select_rows(mask, opt, cand.opt),
            probs=probs,
        )

    def refresh_and_update_probs(
        self, cand: Candidates, key: jax.Array, last_episode_length: jax.Array
    ) -> Candidates:
        """Alg. 4 lines 6-15, sequentially over k as written: a refresh of ω̂_k is seen by the
        distance test of every later k."""
        rate = 1.0 / jnp.asarray(last_episode_length, jnp.float32)
        keys = jax.random.split(key, self.n)

        def body(k, cand: Candidates) -> Candidates:
            omega = self.parts.to_omega(cand.logits)
            distance = jnp.abs(omega - omega[k]).sum(axis=-1)  # d_ω: L1 (Appendix C)
            others = jnp.arange(self.n) != k
            close = jnp.any((distance <= self.hp.distance_threshold) & others)
            rare = cand.probs[k] <= self.hp.probability_threshold
            refresh = close | rare
            momentum = (1.0 - rate) * cand.probs[k] + rate * (k == cand.worst)
            cand = cand.replace(probs=cand.probs.at[k].set(momentum))
            return self._refresh(cand, k, refresh, keys[k])

        cand = jax.lax.fori_loop(0, self.n, body, cand)
        return cand.replace(probs=cand.probs / cand.probs.sum())

    def update_probs_only(self, cand: Candidates, last_episode_length: jax.Array) -> Candidates:
        """The official code's actor update: only the frequency EMA (refresh at episode start)."""
        rate = 1.0 / jnp.asarray(last_episode_length, jnp.float32)
        onehot = jax.nn.one_hot(cand.worst, self.n, dtype=jnp.float32)
        return cand.replace(probs=(1.0 - rate) * cand.probs + rate * onehot)

    def refresh_at_episode_start(self, state: LearnerState) -> LearnerState:
        """The official code's refresh (in get_omega): first the first member of every pair
        closer than d_thre, then every candidate with p_k < p_thre; then normalise p."""
        key, k_dist, k_prob = jax.random.split(state.key, 3)
        cand = state.candidates
        omega = self.parts.to_omega(cand.logits)
        distance = jnp.abs(omega[:, None, :] - omega[None, :, :]).sum(axis=-1)
        upper = jnp.triu(jnp.ones((self.n, self.n), bool), k=1)
        close = jnp.any((distance <= self.hp.distance_threshold) & upper, axis=1)
        keys = jax.random.split(k_dist, self.n)
        cand = jax.lax.fori_loop(
            0, self.n, lambda k, c: self._refresh(c, k, close[k], keys[k]), cand
        )
        rare = cand.probs < self.hp.probability_threshold
        keys = jax.random.split(k_prob, self.n)
        cand = jax.lax.fori_loop(
            0, self.n, lambda k, c: self._refresh(c, k, rare[k], keys[k]), cand
        )
        cand = cand.replace(probs=cand.probs / cand.probs.sum())
        return state.replace(candidates=cand, key=key)

    # -- the max-min step ------------------------------------------------------------------
    def candidate_means(self, nets: Networks, actor_params, logits: jax.Array, obs: jax.Array):
        """mean_i Q_φ1(s_i, μ_θ(s_i), ω̂_k) for every k: shape (N,)."""
        parts = self.parts
        action = parts.policy(actor_params, obs)
        omega = parts.to_omega(logits)
        shape = (self.n, obs.shape[0])
        q = parts.q1(
            nets.critic,
            jnp.broadcast_to(obs, (*shape, obs.shape[-1])),
            jnp.broadcast_to(action, (*shape, action.shape[-1])),
            jnp.broadcast_to(omega[:, None, :], (*shape, omega.shape[-1])),
        )
        return q.mean(axis=-1)

    def actor_step(self, nets: Networks, cand: Candidates, batch: Batch, key, last_episode_length):
        parts = self.parts
        means = jax.lax.stop_gradient(
            self.candidate_means(nets, nets.actor, cand.logits, batch.obs)
        )
        worst = jnp.argmin(means).astype(jnp.int32)  # Alg. 4 line 2
        if self.hp.worst_ties_to_last:  # official code: the last of equal means
            worst = (self.n - 1 - jnp.argmin(means[::-1])).astype(jnp.int32)

        def worst_mean(actor_params, logits):
            action = parts.policy(actor_params, batch.obs)
            omega = jnp.broadcast_to(parts.to_omega(logits[worst]), batch.omega.shape)
            return jnp.mean(parts.q1(nets.critic, batch.obs, action, omega))

        if self.soft:
            # Appendix B, eq. (8): θ ascends Σ_k p_k mean_i Q(s_i, μ(s_i), ω̂_k); ω̂_k' still
            # descends the worst candidate's mean, so only its ω-gradient is taken from it.
            grad_logits = jax.grad(worst_mean, argnums=1)(nets.actor, cand.logits)
            value, grad_theta = jax.value_and_grad(
                lambda theta: jnp.dot(
                    cand.probs, self.candidate_means(nets, theta, cand.logits, batch.obs)
                )
            )(nets.actor)
        else:
            value, (grad_theta, grad_logits) = jax.value_and_grad(worst_mean, argnums=(0, 1))(
                nets.actor, cand.logits
            )
        # Alg. 4 lines 3-4: simultaneous ascent on θ and descent on ω̂_k'.
        actor, actor_opt = parts.apply_actor_grads(nets, jax.tree.map(jnp.negative, grad_theta))
        updates, opt = jax.vmap(self.tx.update)(grad_logits, cand.opt, cand.logits)
        mask = jnp.arange(self.n) == worst
        cand = cand.replace(
            logits=_select_rows(mask, optax.apply_updates(cand.logits, updates), cand.logits),
            opt=_select_rows(mask, opt, cand.opt),
            worst=worst,
            objective=means,
        )
        if self.hp.refresh_at == "actor_update":
            cand = self.refresh_and_update_probs(cand, key, last_episode_length)
        else:
            cand = self.update_probs_only(cand, last_episode_length)
        return actor, actor_opt, cand, -value

    # -- the episode's ω (host side) -------------------------------------------------------
    def episode_omega(self, state: LearnerState, rng: np.random.Generator, step: int) -> np.ndarray:
        """Eq. (9): U(Ω) for t ≤ T_rand, else the projected Gaussian mixture around ω̂."""
        spec = self.parts.spec
        low, high = np.asarray(spec.omega_low), np.asarray(spec.omega_high)
        if step <= self.hp.start_steps:
            return rng.uniform(low, high)
        logits, probs = jax.device_get((state.candidates.logits, state.candidates.probs))
        # ω̂ in float64 on the host, not Parts.to_omega (float32, l + len·sigmoid): that would
        # round every episode's ω differently and so change every run's results bit for bit.
        omega_hat = low + (high - low) / (1.0 + np.exp(-np.asarray(logits, np.float64)))
        probs = np.asarray(probs, np.float64)
        k = rng.choice(self.n, p=probs / probs.sum())
        std = float(omega_std_fraction(self.hp, step, self.parts.total_steps)) * (high - low)
        return np.clip(omega_hat[k] + rng.normal(0.0, std), low, high)


def _make(name: str, soft: bool, spec: EnvSpec, hp: Hyperparameters, total_steps: int) -> Algorithm:
    parts = Parts(spec, hp, total_steps, use_omega=True)
    candidates = CandidateSet(parts, soft=soft)
    return assemble(
        name,
        parts,
        candidates.actor_step,
        candidates.init,
        episode_omega=candidates.episode_omega,
        on_episode_start=(
            candidates.refresh_at_episode_start if hp.refresh_at == "episode_start" else None
        ),
    )


def make_m2td3(spec: EnvSpec, hp: Hyperparameters, total_steps: int) -> Algorithm:
    return _make("m2td3", False, spec, hp, total_steps)


def make_soft_m2td3(spec: EnvSpec, hp: Hyperparameters, total_steps: int) -> Algorithm:
    return _make("soft-m2td3", True, spec, hp, total_steps)


def make_m2ddpg(spec: EnvSpec, hp: Hyperparameters, total_steps: int) -> Algorithm:
    """M2-DDPG: M2TD3's candidates, refresh, frequencies and sampler on a DDPG learner (its
    defaults, presets.DDPG: one critic, no target smoothing, no delayed update)."""
    return _make("m2ddpg", False, spec, hp, total_steps)
