"""The TD3 skeleton every off-policy learner here is assembled from (seed Alg. 2 lines 21-27).

A learner is the clipped double-Q critic step (Alg. 3), plus an *actor step* that differs per
method (TD3's ascent, M2TD3's max-min step), run every ``policy_delay`` steps together with the
Polyak target update, all inside one jitted ``update``.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, Literal, Protocol

import jax
import jax.numpy as jnp
import numpy as np
import optax

from m2td3.algorithms.base import (
    AdversaryPolicy,
    Algorithm,
    Batch,
    Candidates,
    EnvSpec,
    Hyperparameters,
    LearnerState,
    Networks,
    omega_std_fraction,
)
from m2td3.algorithms.flat import Flattener
from m2td3.algorithms.networks import Actor, Critic
from m2td3.algorithms.omega_maps import omega_to_action

#: A method's own learnable state, beside the networks: M2TD3's candidates, m2td3-adv's
#: adversary policy, or nothing (TD3, DR, M3DDPG).
MethodState = Candidates | AdversaryPolicy | None


class ActorStep(Protocol):
    """The method's actor step: (θ, its Adam state, the method's updated own state, loss)."""

    def __call__(
        self,
        nets: Networks,
        own: MethodState,
        batch: Batch,
        key: jax.Array,
        last_episode_length: jax.Array,
    ) -> tuple[Any, Any, MethodState, jax.Array]: ...


class Parts:
    """Networks, optimisers and the shared maths of one learner, bound to an env spec."""

    def __init__(
        self,
        spec: EnvSpec,
        hp: Hyperparameters,
        total_steps: int,
        use_omega: bool,
        omega_target: Callable[..., jax.Array] | None = None,
    ):
        """``omega_target(parts, nets, batch, next_action, key, step, extra)`` gives the ω of the
        critic's target (default: TD3-style smoothing, :meth:`smoothed_omega`); ``extra`` is the
        method's own learnable state (:data:`MethodState`: M2TD3's candidates, an adversary
        policy)."""
        self.spec, self.hp, self.total_steps, self.use_omega = spec, hp, total_steps, use_omega
        self.omega_target = omega_target or Parts.smoothed_omega
        self.actor = Actor(spec.action_dim, float(spec.max_action), tuple(hp.hidden))
        self.critic = Critic(tuple(hp.hidden))
        self.actor_tx = optax.adam(hp.lr_actor)
        self.critic_tx = optax.adam(hp.lr_critic)
        self.omega_low = jnp.asarray(spec.omega_low, jnp.float32)
        self.omega_high = jnp.asarray(spec.omega_high, jnp.float32)
        self.omega_length = self.omega_high - self.omega_low
        self._example_obs = jnp.zeros((1, spec.obs_dim), jnp.float32)
        self._example_critic_input = self.critic_inputs(
            self._example_obs,
            jnp.zeros((1, spec.action_dim), jnp.float32),
            jnp.zeros((1, spec.omega_dim), jnp.float32),
        )
        key = jax.random.PRNGKey(0)
        self.actor_flat = Flattener(jax.eval_shape(self.actor.init, key, self._example_obs))
        self.critic_flat = Flattener(
            jax.eval_shape(self.critic.init, key, self._example_critic_input)
        )

    def to_omega(self, logits: jax.Array) -> jax.Array:
        """ω̂ = l + (u - l)·sigmoid(w): a candidate can never leave Ω."""
        return self.omega_low + self.omega_length * jax.nn.sigmoid(logits)

    def to_logits(self, omega: jax.Array) -> jax.Array:
        fraction = jnp.clip((omega - self.omega_low) / self.omega_length, 1e-6, 1.0 - 1e-6)
        return jnp.log(fraction) - jnp.log1p(-fraction)

    def critic_inputs(self, obs: jax.Array, action: jax.Array, omega: jax.Array) -> jax.Array:
        """(s, a, ω) as the critic sees them; with ``omega_input=normalized`` ω enters as its
        affine image in [-1, 1]^d (everything outside the critic stays in ω units)."""
        if not self.use_omega:
            return jnp.concatenate([obs, action], axis=-1)
        if self.hp.omega_input == "normalized":
            omega = omega_to_action(self, omega)
        parts = [obs, action, omega]
        return jnp.concatenate(parts, axis=-1)

    def q1(self, critic_flat: jax.Array, obs: jax.Array, action: jax.Array, omega: jax.Array):
        """Q_φ1 alone (the critic the actor and the candidates are trained on)."""
        inputs = self.critic_inputs(obs, action, omega)
        return self.critic.apply(self.critic_flat.unravel(critic_flat[0]), inputs)

    def init_networks(self, key: jax.Array) -> Networks:
        k_actor, k_critic = jax.random.split(key)
        actor = self.actor_flat.ravel(self.actor.init(k_actor, self._example_obs))
        critic = jnp.stack(
            [
                self.critic_flat.ravel(self.critic.init(k, self._example_critic_input))
                for k in jax.random.split(k_critic, self.hp.n_critics)
            ]
        )
        return Networks(
            actor=actor,
            # Separate buffers: update() donates its state, and XLA refuses aliased donations.
            actor_target=jnp.copy(actor),
            actor_opt=self.actor_tx.init(actor),
            critic=critic,
            critic_target=jnp.copy(critic),
            critic_opt=self.critic_tx.init(critic),
        )

    def policy(self, actor_flat: jax.Array, obs: jax.Array) -> jax.Array:
        """μ_θ(s) from the flat parameter vector."""
        return self.actor.apply(self.actor_flat.unravel(actor_flat), obs)

    def critics_q(self, critic_flat: jax.Array, inputs: jax.Array) -> jax.Array:
        """(Q_φ1, …, Q_φn) on critic inputs: shape (n_critics, batch)."""
        return jax.vmap(lambda row: self.critic.apply(self.critic_flat.unravel(row), inputs))(
            critic_flat
        )

    def target_omega_std(self, step: jax.Array) -> jax.Array:
        """Σ̃_ω: a multiple of the behaviour Σ_ω (paper) or a constant fraction (official code)."""
        if self.hp.target_omega_std is not None:
            return self.hp.target_omega_std * self.omega_length
        fraction = omega_std_fraction(self.hp, step, self.total_steps)
        return self.hp.target_omega_std_factor * fraction * self.omega_length

    def smoothed_targets(
        self, nets: Networks, batch: Batch, key: jax.Array, step: jax.Array, extra: Any = None
    ) -> tuple[jax.Array, jax.Array]:
        """Alg. 3 lines 2-3: ã = clip_A(μ_θ'(s') + clip(N(0, Σ̃_a))) and the target ω
        (ω unchanged when the critic does not take it)."""
        hp, max_action = self.hp, float(self.spec.max_action)
        k_action, k_omega = jax.random.split(key)
        noise = jax.random.normal(k_action, batch.action.shape) * (
            hp.target_action_noise * max_action
        )
        clip = hp.target_action_clip * max_action
        next_action = jnp.clip(
            self.policy(nets.actor_target, batch.next_obs) + jnp.clip(noise, -clip, clip),
            -max_action,
            max_action,
        )
        next_omega = batch.omega
        if self.use_omega:
            next_omega = self.omega_target(self, nets, batch, next_action, k_omega, step, extra)
        return next_action, next_omega

    def smoothed_omega(
        self,
        nets: Networks,
        batch: Batch,
        next_action: jax.Array,
        key: jax.Array,
        step: jax.Array,
        extra: Any = None,
    ) -> jax.Array:
        """Alg. 3 line 3: ω̃' = Π_Ω(ω + clip(N(0, Σ̃_ω), ±target_omega_clip·len))."""
        bound = self.hp.target_omega_clip * self.omega_length
        eps = jax.random.normal(key, batch.omega.shape) * self.target_omega_std(step)
        return jnp.clip(batch.omega + jnp.clip(eps, -bound, bound), self.omega_low, self.omega_high)

    def critic_step(
        self, nets: Networks, batch: Batch, key: jax.Array, step: jax.Array, extra: Any = None
    ) -> tuple[Networks, jax.Array]:
        """Alg. 3: y = r + γ(1 - h) min_j Q'_j(s', ã, ω̃') (clipped double Q with two critics,
        DDPG's target with one), MSE summed over the critics."""
        hp = self.hp
        next_action, next_omega = self.smoothed_targets(nets, batch, key, step, extra)
        target_q = self.critics_q(
            nets.critic_target, self.critic_inputs(batch.next_obs, next_action, next_omega)
        ).min(axis=0)
        y = jax.lax.stop_gradient(batch.reward + hp.gamma * (1.0 - batch.terminated) * target_q)

        def loss_fn(params: Any) -> jax.Array:
            q = self.critics_q(params, self.critic_inputs(batch.obs, batch.action, batch.omega))
            return jnp.mean((q - y) ** 2, axis=1).sum()

        loss, grads = jax.value_and_grad(loss_fn)(nets.critic)
        updates, critic_opt = self.critic_tx.update(grads, nets.critic_opt, nets.critic)
        critic = optax.apply_updates(nets.critic, updates)
        return nets.replace(critic=critic, critic_opt=critic_opt), loss

    def apply_actor_grads(self, nets: Networks, grads: Any) -> tuple[Any, Any]:
        updates, actor_opt = self.actor_tx.update(grads, nets.actor_opt, nets.actor)
        return optax.apply_updates(nets.actor, updates), actor_opt

    def polyak(self, nets: Networks) -> Networks:
        tau = self.hp.tau
        return nets.replace(
            actor_target=(1.0 - tau) * nets.actor_target + tau * nets.actor,
            critic_target=(1.0 - tau) * nets.critic_target + tau * nets.critic,
        )


def assemble(
    name: str,
    parts: Parts,
    actor_step: ActorStep,
    init_own: Callable[[jax.Array], MethodState],
    episode_omega: Callable[[LearnerState, np.random.Generator, int], np.ndarray | None],
    on_episode_start: Callable[[LearnerState], LearnerState] | None = None,
    own_slot: Literal["candidates", "adversary"] = "candidates",
) -> Algorithm:
    """Build the :class:`Algorithm` record: jitted ``update`` with the TD3 schedule.

    ``init_own(key)`` makes the method's own learnable state, kept in the ``own_slot`` field of
    :class:`LearnerState`; the critic's target (as ``extra``) and the actor step get it."""
    hp = parts.hp

    def init(key: jax.Array) -> LearnerState:
        k_nets, k_own, k_state = jax.random.split(key, 3)
        slots: dict[str, MethodState] = {"candidates": None, "adversary": None}
        slots[own_slot] = init_own(k_own)
        return LearnerState(
            nets=parts.init_networks(k_nets),
            key=k_state,
            critic_loss=jnp.zeros((), jnp.float32),
            actor_loss=jnp.zeros((), jnp.float32),
            **slots,
        )

    def update(
        state: LearnerState, rows: jax.Array, step: jax.Array, last_episode_length: jax.Array
    ) -> tuple[LearnerState, dict[str, jax.Array]]:
        batch = Batch.from_rows(rows, parts.spec)
        key, k_critic, k_actor = jax.random.split(state.key, 3)
        own = getattr(state, own_slot)
        nets, critic_loss = parts.critic_step(state.nets, batch, k_critic, step, own)

        def with_actor(operand):
            nets, own, actor_loss = operand
            actor, actor_opt, own, actor_loss = actor_step(
                nets, own, batch, k_actor, last_episode_length
            )
            return (
                parts.polyak(nets.replace(actor=actor, actor_opt=actor_opt)),
                own,
                actor_loss,
            )

        # Alg. 2 line 24: the actor/candidate and target updates every T_freq steps.
        nets, own, actor_loss = jax.lax.cond(
            step % hp.policy_delay == 0,
            with_actor,
            lambda operand: operand,
            (nets, own, state.actor_loss),
        )
        new_state = state.replace(
            nets=nets,
            key=key,
            critic_loss=critic_loss,
            actor_loss=actor_loss,
            **{own_slot: own},
        )
        metrics = {"critic_loss": critic_loss, "actor_loss": actor_loss}
        if isinstance(new_state.candidates, Candidates):
            candidates = new_state.candidates
            metrics |= {
                "worst_candidate": candidates.worst,
                "candidate_omega": parts.to_omega(candidates.logits),
                "candidate_prob": candidates.probs,
            }
        return new_state, metrics

    def act(actor_flat: jax.Array, obs: jax.Array) -> jax.Array:
        return parts.policy(actor_flat, obs)

    def actor_params(state: LearnerState) -> Any:
        return parts.actor_flat.unravel(state.nets.actor)

    def omega_hat(state: LearnerState) -> np.ndarray | None:
        if not isinstance(state.candidates, Candidates):
            return None
        return np.asarray(parts.to_omega(state.candidates.logits))

    def q1(state: LearnerState, obs: jax.Array, action: jax.Array, omega: jax.Array):
        return parts.q1(state.nets.critic, obs, action, omega)

    return Algorithm(
        name=name,
        hp=hp,
        spec=parts.spec,
        total_steps=parts.total_steps,
        critic_uses_omega=parts.use_omega,
        init=jax.jit(init),
        act=jax.jit(act),
        actor_params=actor_params,
        update=jax.jit(update, donate_argnums=0),
        on_episode_start=jax.jit(on_episode_start) if on_episode_start else None,
        actor_template=lambda: parts.actor_flat.unravel(jnp.zeros(parts.actor_flat.size)),
        actor_vector=parts.actor_flat.ravel,
        q1=jax.jit(q1),
        omega_hat=omega_hat,
        episode_omega=episode_omega,
    )
