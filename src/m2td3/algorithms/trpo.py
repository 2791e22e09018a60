"""TRPO (Schulman et al., 2015) as pure JAX functions, for RARL (TRPO) (seed Table 8).

Policy: a Gaussian whose mean is the shared actor network (max_action · tanh(MLP(s)), so a
checkpoint loads like any other policy) with a learned state-independent log std. Advantages by
GAE(γ, λ) with a value network trained by Adam regression. The policy step is the natural
gradient by conjugate gradient on Fisher-vector products (Hessian-vector products of the mean
KL), scaled to the KL radius δ, then a backtracking line search that accepts the first step whose
mean KL ≤ δ and whose surrogate advantage improves (else the parameters stay as they were).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, cast

import flax.linen as nn
import jax
import jax.numpy as jnp
import optax
from flax import struct

from m2td3.algorithms.flat import Flattener
from m2td3.algorithms.networks import MLP, Actor


@dataclass(frozen=True)
class TRPOConfig:
    max_kl: float = 0.01
    cg_iterations: int = 10
    cg_damping: float = 0.1
    backtrack_steps: int = 10
    backtrack_ratio: float = 0.5
    gae_lambda: float = 0.97
    value_lr: float = 1e-3
    value_epochs: int = 5
    value_batch: int = 256
    init_log_std: float = -0.5

    @classmethod
    def from_hyperparameters(cls, hp: Any) -> TRPOConfig:
        """Each of them a hyperparameter (``--set trpo_max_kl=0.02``, …): ``trpo_<name>``."""
        return cls(**{name: getattr(hp, f"trpo_{name}") for name in cls.__dataclass_fields__})


class Value(nn.Module):
    hidden: tuple[int, ...] = (256, 256)

    @nn.compact
    def __call__(self, obs: jax.Array) -> jax.Array:
        return MLP((*self.hidden, 1))(obs)[..., 0]


class TRPOState(struct.PyTreeNode):
    policy: jax.Array  # flat: actor parameters, then log std (action_dim)
    value: jax.Array  # flat value-network parameters
    value_opt: optax.OptState
    key: jax.Array


class Rollout(struct.PyTreeNode):
    obs: jax.Array  # (T, obs_dim)
    action: jax.Array  # (T, action_dim), the Gaussian sample before the env clips it
    reward: jax.Array  # (T,)
    next_obs: jax.Array
    terminated: jax.Array  # (T,) 1 where the episode terminated (no bootstrap)
    done: jax.Array  # (T,) 1 where the episode ended (terminated or truncated)
    mask: jax.Array  # (T,) 1 for collected steps, 0 for padding (one compiled shape)


def masked_mean(x: jax.Array, mask: jax.Array) -> jax.Array:
    weights = mask.reshape(mask.shape + (1,) * (x.ndim - mask.ndim))
    return jnp.sum(x * weights) / jnp.maximum(jnp.sum(weights) * (x.size // mask.size), 1.0)


class TRPO:
    """The maths of one TRPO learner bound to its dimensions."""

    def __init__(
        self,
        obs_dim: int,
        action_dim: int,
        max_action: float,
        hidden: tuple[int, ...],
        gamma: float,
        config: TRPOConfig | None = None,
    ):
        self.config = config or TRPOConfig()
        self.gamma = gamma
        self.action_dim = action_dim
        self.actor = Actor(action_dim, max_action, hidden)
        self.value_net = Value(hidden)
        example = jnp.zeros((1, obs_dim), jnp.float32)
        key = jax.random.PRNGKey(0)
        self.actor_flat = Flattener(jax.eval_shape(self.actor.init, key, example))
        self.value_flat = Flattener(jax.eval_shape(self.value_net.init, key, example))
        self.value_tx = optax.adam(self.config.value_lr)
        self._example = example

    def init(self, key: jax.Array) -> TRPOState:
        k_pi, k_v, k_state = jax.random.split(key, 3)
        actor = self.actor_flat.ravel(self.actor.init(k_pi, self._example))
        log_std = jnp.full((self.action_dim,), self.config.init_log_std, jnp.float32)
        value = self.value_flat.ravel(self.value_net.init(k_v, self._example))
        return TRPOState(
            jnp.concatenate([actor, log_std]), value, self.value_tx.init(value), k_state
        )

    # -- policy ----------------------------------------------------------------------------
    def split(self, policy: jax.Array) -> tuple[jax.Array, jax.Array]:
        return policy[: self.actor_flat.size], policy[self.actor_flat.size :]

    def mean(self, policy: jax.Array, obs: jax.Array) -> jax.Array:
        actor, _ = self.split(policy)
        return cast(jax.Array, self.actor.apply(self.actor_flat.unravel(actor), obs))

    def actor_params(self, policy: jax.Array):
        return self.actor_flat.unravel(self.split(policy)[0])

    def log_prob(self, policy: jax.Array, obs: jax.Array, action: jax.Array) -> jax.Array:
        _, log_std = self.split(policy)
        z = (action - self.mean(policy, obs)) / jnp.exp(log_std)
        return jnp.sum(-0.5 * z**2 - log_std - 0.5 * jnp.log(2 * jnp.pi), axis=-1)

    def sample(self, policy: jax.Array, obs: jax.Array, key: jax.Array) -> jax.Array:
        _, log_std = self.split(policy)
        noise = jax.random.normal(key, (*obs.shape[:-1], self.action_dim))
        return self.mean(policy, obs) + jnp.exp(log_std) * noise

    def kl(self, old: jax.Array, new: jax.Array, obs: jax.Array, mask: jax.Array) -> jax.Array:
        """Mean KL(π_old(·|s) ‖ π_new(·|s)) of the diagonal Gaussians over the masked steps."""
        mu_old, mu_new = self.mean(old, obs), self.mean(new, obs)
        ls_old, ls_new = self.split(old)[1], self.split(new)[1]
        var_old, var_new = jnp.exp(2 * ls_old), jnp.exp(2 * ls_new)
        per_dim = ls_new - ls_old + (var_old + (mu_old - mu_new) ** 2) / (2 * var_new) - 0.5
        return masked_mean(jnp.sum(per_dim, axis=-1), mask)

    # -- advantages --------------------------------------------------------------------------
    def values(self, value: jax.Array, obs: jax.Array) -> jax.Array:
        return cast(jax.Array, self.value_net.apply(self.value_flat.unravel(value), obs))

    def advantages(self, value: jax.Array, rollout: Rollout) -> tuple[jax.Array, jax.Array]:
        """GAE(γ, λ): bootstraps through truncation, not termination; cut at episode ends."""
        v = self.values(value, rollout.obs)
        v_next = self.values(value, rollout.next_obs)
        delta = rollout.reward + self.gamma * (1.0 - rollout.terminated) * v_next - v
        decay = self.gamma * self.config.gae_lambda * (1.0 - rollout.done)

        def backward(carry, inputs):
            d, c = inputs
            carry = d + c * carry
            return carry, carry

        _, adv = jax.lax.scan(backward, 0.0, (delta, decay), reverse=True)
        return adv, adv + v

    # -- the TRPO step -----------------------------------------------------------------------
    def surrogate(self, policy, obs, action, advantage, old_log_prob, mask) -> jax.Array:
        ratio = jnp.exp(self.log_prob(policy, obs, action) - old_log_prob)
        return masked_mean(ratio * advantage, mask)

    def policy_step(self, policy: jax.Array, obs, action, advantage, mask):
        """One natural-gradient step with a KL-constrained backtracking line search."""
        cfg = self.config
        old_log_prob = jax.lax.stop_gradient(self.log_prob(policy, obs, action))
        mean = masked_mean(advantage, mask)
        std = jnp.sqrt(masked_mean((advantage - mean) ** 2, mask))
        advantage = (advantage - mean) / (std + 1e-8) * mask
        objective = lambda p: self.surrogate(p, obs, action, advantage, old_log_prob, mask)  # noqa: E731
        grad = jax.grad(objective)(policy)
        old = jax.lax.stop_gradient(policy)

        def fisher_vector(v):
            kl_grad = lambda p: jax.grad(lambda q: self.kl(old, q, obs, mask))(p)  # noqa: E731
            return jax.jvp(kl_grad, (policy,), (v,))[1] + cfg.cg_damping * v

        direction = conjugate_gradient(fisher_vector, grad, cfg.cg_iterations)
        shs = jnp.dot(direction, fisher_vector(direction))
        full_step = jnp.sqrt(2.0 * cfg.max_kl / jnp.maximum(shs, 1e-12)) * direction

        return self.line_search(policy, full_step, objective, lambda p: self.kl(old, p, obs, mask))

    def line_search(self, policy, full_step, objective, kl_to_old):
        """Try policy + ratio^i · full_step for i = 0, 1, …; keep the first whose KL to the old
        policy is ≤ δ and whose surrogate improves; otherwise keep the old policy."""
        cfg = self.config
        base = objective(policy)

        def search(carry, i):
            accepted, chosen, kl, gain = carry
            candidate = policy + (cfg.backtrack_ratio**i) * full_step
            c_kl, c_gain = kl_to_old(candidate), objective(candidate) - base
            ok = (~accepted) & (c_kl <= cfg.max_kl) & (c_gain > 0)
            return (
                accepted | ok,
                jnp.where(ok, candidate, chosen),
                jnp.where(ok, c_kl, kl),
                jnp.where(ok, c_gain, gain),
            ), None

        init = (jnp.array(False), policy, jnp.array(0.0), jnp.array(0.0))
        (accepted, new_policy, kl, gain), _ = jax.lax.scan(
            search, init, jnp.arange(cfg.backtrack_steps)
        )
        return new_policy, {"kl": kl, "surrogate_gain": gain, "accepted": accepted}

    def value_step(self, state: TRPOState, obs: jax.Array, returns: jax.Array, mask: jax.Array):
        """A few epochs of minibatch Adam on (V(s) - return)² over the masked steps."""
        cfg = self.config
        n = obs.shape[0]
        batches = max(n // cfg.value_batch, 1)

        def epoch(carry, key):
            value, opt = carry
            order = jax.random.permutation(key, n)[: batches * cfg.value_batch]

            def minibatch(carry, idx):
                value, opt = carry
                loss, grads = jax.value_and_grad(
                    lambda v: masked_mean((self.values(v, obs[idx]) - returns[idx]) ** 2, mask[idx])
                )(value)
                updates, opt = self.value_tx.update(grads, opt, value)
                return (optax.apply_updates(value, updates), opt), loss

            (value, opt), losses = jax.lax.scan(minibatch, (value, opt), order.reshape(batches, -1))
            return (value, opt), losses.mean()

        key, sub = jax.random.split(state.key)
        (value, opt), losses = jax.lax.scan(
            epoch, (state.value, state.value_opt), jax.random.split(sub, cfg.value_epochs)
        )
        return state.replace(value=value, value_opt=opt, key=key), losses[-1]

    def update(self, state: TRPOState, rollout: Rollout):
        """Advantages with the current V, the policy step, then the value regression."""
        advantage, returns = self.advantages(state.value, rollout)
        policy, info = self.policy_step(
            state.policy, rollout.obs, rollout.action, advantage, rollout.mask
        )
        state, value_loss = self.value_step(
            state.replace(policy=policy), rollout.obs, returns, rollout.mask
        )
        return state, {**info, "value_loss": value_loss}


def conjugate_gradient(matvec, b: jax.Array, iterations: int) -> jax.Array:
    """Solve A x = b for symmetric positive-definite A given as ``matvec``."""

    def body(carry, _):
        x, r, p, rr = carry
        ap = matvec(p)
        alpha = rr / jnp.maximum(jnp.dot(p, ap), 1e-12)
        x, r = x + alpha * p, r - alpha * ap
        rr_new = jnp.dot(r, r)
        p = r + (rr_new / jnp.maximum(rr, 1e-12)) * p
        return (x, r, p, rr_new), None

    zero = jnp.zeros_like(b)
    (x, *_), _ = jax.lax.scan(body, (zero, b, b, jnp.dot(b, b)), None, length=iterations)
    return x
