"""TD3 (trained at the reference ω), domain randomisation DR (ω ~ U(Ω) per episode), and the TD3
pieces every off-policy learner here calls by name.

The pieces (seed Alg. 2 lines 21-27, Alg. 3): the policy μ_θ and the critic Q_φ1 on flat
parameter vectors, the smoothed target action, the critic step towards the clipped double-Q
target, one Adam step, the Polyak average, and the :class:`Algorithm` record around a learner's
own ``init`` and ``update``. What a learner's maths needs besides its state (network definitions,
flat layouts, Ω's bounds, the hyperparameters) is fixed when it is built: a :class:`Learner`,
the first argument of every function here.

TD3 and DR use a critic on (s, a) (seed Appendix C) and TD3's actor step: ascent on
mean_i Q_φ1(s_i, μ_θ(s_i)). DR differs only in the ω it trains at.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from dataclasses import dataclass
from functools import partial
from typing import Any, cast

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


@dataclass(frozen=True, eq=False)
class Learner:
    """The fixed part of one learner: the first argument of every function here.

    Plain data: each algorithm binds it with ``functools.partial`` before ``jax.jit``, so its
    arrays enter the compiled update as constants. Compared and hashed by identity (``eq=False``),
    so it can also be a static argument (:data:`compiled_policy`)."""

    spec: EnvSpec
    hp: Hyperparameters
    total_steps: int  # the run length the ω-noise schedule is relative to
    critic_takes_omega: bool  # Q(s, a, ω) (the M2TD3 family, M3DDPG) or Q(s, a) (TD3, DR)
    actor: Actor
    critic: Critic
    actor_flat: Flattener
    critic_flat: Flattener
    # Ω's bounds in float32, as the critic and the candidates see them.
    omega_low: jax.Array
    omega_high: jax.Array
    omega_length: jax.Array


def make_learner(
    spec: EnvSpec, hp: Hyperparameters, total_steps: int, critic_takes_omega: bool
) -> Learner:
    actor = Actor(spec.action_dim, float(spec.max_action), tuple(hp.hidden))
    critic = Critic(tuple(hp.hidden))
    omega_low = jnp.asarray(spec.omega_low, jnp.float32)
    omega_high = jnp.asarray(spec.omega_high, jnp.float32)
    key = jax.random.PRNGKey(0)  # shapes only
    obs, critic_input = example_inputs(spec, critic_takes_omega)
    return Learner(
        spec=spec,
        hp=hp,
        total_steps=total_steps,
        critic_takes_omega=critic_takes_omega,
        actor=actor,
        critic=critic,
        actor_flat=Flattener(jax.eval_shape(actor.init, key, obs)),
        critic_flat=Flattener(jax.eval_shape(critic.init, key, critic_input)),
        omega_low=omega_low,
        omega_high=omega_high,
        omega_length=omega_high - omega_low,
    )


def example_inputs(spec: EnvSpec, critic_takes_omega: bool) -> tuple[jax.Array, jax.Array]:
    """One observation and one critic input of zeros (what Flax's ``init`` takes the shapes of)."""
    width = spec.obs_dim + spec.action_dim + (spec.omega_dim if critic_takes_omega else 0)
    return jnp.zeros((1, spec.obs_dim), jnp.float32), jnp.zeros((1, width), jnp.float32)


# -- the networks ---------------------------------------------------------------------------------
def init_networks(learner: Learner, key: jax.Array) -> Networks:
    """θ and φ_1..φ_n with random values, the targets θ' = θ and φ'_j = φ_j, fresh Adam states
    (Alg. 2 lines 3-4)."""
    hp = learner.hp
    obs, critic_input = example_inputs(learner.spec, learner.critic_takes_omega)
    k_actor, k_critic = jax.random.split(key)
    actor = learner.actor_flat.ravel(learner.actor.init(k_actor, obs))
    critic = jnp.stack(
        [
            learner.critic_flat.ravel(learner.critic.init(k, critic_input))
            for k in jax.random.split(k_critic, hp.n_critics)
        ]
    )
    return Networks(
        actor=actor,
        # Separate buffers: update() donates its state, and XLA refuses aliased donations.
        actor_target=jnp.copy(actor),
        actor_opt=optax.adam(hp.lr_actor).init(actor),
        critic=critic,
        critic_target=jnp.copy(critic),
        critic_opt=optax.adam(hp.lr_critic).init(critic),
    )


def initial_state(
    nets: Networks,
    key: jax.Array,
    candidates: Candidates | None = None,
    adversary: LearnerState | AdversaryPolicy | None = None,
) -> LearnerState:
    """A learner's state before its first update: the losses zero."""
    return LearnerState(
        nets=nets,
        candidates=candidates,
        key=key,
        critic_loss=jnp.zeros((), jnp.float32),
        actor_loss=jnp.zeros((), jnp.float32),
        adversary=adversary,
    )


def policy(learner: Learner, actor_flat: jax.Array, obs: jax.Array) -> jax.Array:
    """μ_θ(s) from the flat parameter vector θ."""
    return cast(jax.Array, learner.actor.apply(learner.actor_flat.unravel(actor_flat), obs))


#: μ_θ(s) compiled once per learner, for the host-side samplers that act between updates.
compiled_policy = jax.jit(policy, static_argnums=0)


def critic_inputs(
    learner: Learner, obs: jax.Array, action: jax.Array, omega: jax.Array
) -> jax.Array:
    """(s, a, ω) as the critic sees them: (s, a) when it does not take ω; with
    ``omega_input=normalized`` ω enters as its affine image in [-1, 1]^d (everything outside the
    critic stays in ω units)."""
    if not learner.critic_takes_omega:
        return jnp.concatenate([obs, action], axis=-1)
    if learner.hp.omega_input == "normalized":
        omega = omega_to_action(learner, omega)
    return jnp.concatenate([obs, action, omega], axis=-1)


def q1(
    learner: Learner, critic_flat: jax.Array, obs: jax.Array, action: jax.Array, omega: jax.Array
) -> jax.Array:
    """Q_φ1(s, a, ω) alone (the critic the actor and the candidates are trained on)."""
    inputs = critic_inputs(learner, obs, action, omega)
    out = learner.critic.apply(learner.critic_flat.unravel(critic_flat[0]), inputs)
    return cast(jax.Array, out)  # apply without mutable collections: the output alone


def critics_q(learner: Learner, critic_flat: jax.Array, inputs: jax.Array) -> jax.Array:
    """(Q_φ1, …, Q_φn) on critic inputs: shape (n_critics, batch)."""

    def one_critic(row: jax.Array) -> jax.Array:
        return cast(jax.Array, learner.critic.apply(learner.critic_flat.unravel(row), inputs))

    return jax.vmap(one_critic)(critic_flat)


# -- the critic step (Alg. 3) ---------------------------------------------------------------------
def smoothed_action(
    learner: Learner, actor_target: jax.Array, next_obs: jax.Array, key: jax.Array
) -> jax.Array:
    """Alg. 3 line 2: ã = clip_A(μ_θ'(s') + clip(N(0, Σ̃_a), ±target_action_clip))."""
    hp, max_action = learner.hp, float(learner.spec.max_action)
    shape = (next_obs.shape[0], learner.spec.action_dim)
    noise = jax.random.normal(key, shape) * (hp.target_action_noise * max_action)
    clip = hp.target_action_clip * max_action
    return jnp.clip(
        policy(learner, actor_target, next_obs) + jnp.clip(noise, -clip, clip),
        -max_action,
        max_action,
    )


def target_omega_std(learner: Learner, step: jax.Array) -> jax.Array:
    """Σ̃_ω: a multiple of the behaviour Σ_ω (paper) or a constant fraction (official code)."""
    hp = learner.hp
    if hp.target_omega_std is not None:
        return hp.target_omega_std * learner.omega_length
    fraction = omega_std_fraction(hp, step, learner.total_steps)
    return hp.target_omega_std_factor * fraction * learner.omega_length


def smoothed_omega(
    learner: Learner, omega: jax.Array, key: jax.Array, step: jax.Array
) -> jax.Array:
    """Alg. 3 line 3: ω̃' = Π_Ω(ω + clip(N(0, Σ̃_ω), ±target_omega_clip·len))."""
    bound = learner.hp.target_omega_clip * learner.omega_length
    eps = jax.random.normal(key, omega.shape) * target_omega_std(learner, step)
    return jnp.clip(omega + jnp.clip(eps, -bound, bound), learner.omega_low, learner.omega_high)


def critic_step(
    learner: Learner,
    nets: Networks,
    batch: Batch,
    next_action: jax.Array,
    next_omega: jax.Array,
) -> tuple[Networks, jax.Array]:
    """Alg. 3 lines 4-8: y = r + γ(1 - h) min_j Q_φ'j(s', ã, ω̃') (clipped double Q with two
    critics, DDPG's target with one), then one Adam step on the MSE summed over the critics."""
    hp = learner.hp
    next_inputs = critic_inputs(learner, batch.next_obs, next_action, next_omega)
    target_q = critics_q(learner, nets.critic_target, next_inputs).min(axis=0)
    y = jax.lax.stop_gradient(batch.reward + hp.gamma * (1.0 - batch.terminated) * target_q)
    inputs = critic_inputs(learner, batch.obs, batch.action, batch.omega)

    def loss_fn(critic: jax.Array) -> jax.Array:
        return jnp.mean((critics_q(learner, critic, inputs) - y) ** 2, axis=1).sum()

    loss, grads = jax.value_and_grad(loss_fn)(nets.critic)
    critic, critic_opt = adam_step(hp.lr_critic, nets.critic, grads, nets.critic_opt)
    return nets.replace(critic=critic, critic_opt=critic_opt), loss


# -- the delayed steps ----------------------------------------------------------------------------
def adam_step(lr: float, params: Any, grads: Any, opt_state: Any) -> tuple[Any, Any]:
    """One Adam step down ``grads`` (the seed writes SGD steps and uses Adam, Appendix A)."""
    updates, opt_state = optax.adam(lr).update(grads, opt_state, params)
    return optax.apply_updates(params, updates), opt_state


def polyak_average(target: jax.Array, online: jax.Array, tau: float) -> jax.Array:
    return (1.0 - tau) * target + tau * online


def polyak(nets: Networks, tau: float) -> Networks:
    """Alg. 2 line 26: θ' ← (1 - τ)θ' + τθ, φ'_j ← (1 - τ)φ'_j + τφ_j."""
    return nets.replace(
        actor_target=polyak_average(nets.actor_target, nets.actor, tau),
        critic_target=polyak_average(nets.critic_target, nets.critic, tau),
    )


def no_delayed_update(state: LearnerState, *unused: Any) -> LearnerState:
    """The steps between two delayed updates (Alg. 2 line 24 false): the state as it is."""
    return state


# -- the Algorithm record -------------------------------------------------------------------------
def actor_params(learner: Learner, state: LearnerState) -> Any:
    return learner.actor_flat.unravel(state.nets.actor)


def actor_template(learner: Learner) -> Any:
    return learner.actor_flat.unravel(jnp.zeros(learner.actor_flat.size))


def state_q1(
    learner: Learner, state: LearnerState, obs: jax.Array, action: jax.Array, omega: jax.Array
) -> jax.Array:
    return q1(learner, state.nets.critic, obs, action, omega)


def no_omega_hat(state: LearnerState) -> None:
    """Learners without worst-case candidates."""
    return None


def reference_omega(state: LearnerState, rng: np.random.Generator, step: int) -> None:
    """TD3's episodes: the env keeps its reference ω."""
    return None


def uniform_omega(spec: EnvSpec, rng: np.random.Generator) -> np.ndarray:
    return rng.uniform(spec.omega_low, spec.omega_high)


def uniform_episode_omega(
    spec: EnvSpec, state: LearnerState, rng: np.random.Generator, step: int
) -> np.ndarray:
    """DR's (and M3DDPG's) episodes: ω ~ U(Ω)."""
    return uniform_omega(spec, rng)


def uniform_step_omega(
    spec: EnvSpec, state: LearnerState, obs: np.ndarray, rng: np.random.Generator, step: int
) -> np.ndarray:
    """``omega_per_step``: ω ~ U(Ω) at every step (random forces, seed Appendix J)."""
    return uniform_omega(spec, rng)


def algorithm_record(
    name: str,
    learner: Learner,
    init: Callable[[jax.Array], LearnerState],
    update: Callable[..., tuple[LearnerState, dict[str, jax.Array]]],
    episode_omega: Callable[[LearnerState, np.random.Generator, int], np.ndarray | None],
    on_episode_start: Callable[[LearnerState], LearnerState] | None = None,
    omega_hat: Callable[[LearnerState], np.ndarray | None] = no_omega_hat,
) -> Algorithm:
    """The :class:`Algorithm` record of a learner: its own ``init``, ``update`` and ω samplers
    (each already bound to ``learner``), and the policy and critic functions every learner has."""
    return Algorithm(
        name=name,
        hp=learner.hp,
        spec=learner.spec,
        total_steps=learner.total_steps,
        critic_uses_omega=learner.critic_takes_omega,
        init=jax.jit(init),
        act=jax.jit(partial(policy, learner)),
        actor_params=partial(actor_params, learner),
        update=jax.jit(update, donate_argnums=0),
        on_episode_start=None if on_episode_start is None else jax.jit(on_episode_start),
        actor_template=partial(actor_template, learner),
        actor_vector=learner.actor_flat.ravel,
        q1=jax.jit(partial(state_q1, learner)),
        omega_hat=omega_hat,
        episode_omega=episode_omega,
    )


# -- TD3 and DR -----------------------------------------------------------------------------------
def init(learner: Learner, key: jax.Array) -> LearnerState:
    # The middle key is what the M2TD3 family draws its candidates from; TD3 has none.
    k_nets, _, k_state = jax.random.split(key, 3)
    return initial_state(init_networks(learner, k_nets), k_state)


def update(
    learner: Learner,
    state: LearnerState,
    rows: jax.Array,
    step: jax.Array,
    last_episode_length: jax.Array,
) -> tuple[LearnerState, dict[str, jax.Array]]:
    """The learning of one environment step (Alg. 2 lines 22-27 with a critic on (s, a))."""
    hp = learner.hp
    batch = Batch.from_rows(rows, learner.spec)  # Alg. 2 line 22
    key, k_critic, k_actor = jax.random.split(state.key, 3)
    # Alg. 3 (line 23): ã smoothed, the critic ignores ω (the second key is M2TD3's ω noise).
    k_action, _ = jax.random.split(k_critic)
    next_action = smoothed_action(learner, state.nets.actor_target, batch.next_obs, k_action)
    nets, critic_loss = critic_step(learner, state.nets, batch, next_action, batch.omega)
    state = state.replace(nets=nets, key=key, critic_loss=critic_loss)
    # Alg. 2 lines 24-27: the actor step and the targets every T_freq = policy_delay steps.
    state = jax.lax.cond(
        step % hp.policy_delay == 0,
        partial(delayed_update, learner),
        no_delayed_update,
        state,
        batch,
        k_actor,
        last_episode_length,
    )
    return state, {"critic_loss": state.critic_loss, "actor_loss": state.actor_loss}


def delayed_update(
    learner: Learner,
    state: LearnerState,
    batch: Batch,
    key: jax.Array,
    last_episode_length: jax.Array,
) -> LearnerState:
    """TD3's actor step, θ ascending mean_i Q_φ1(s_i, μ_θ(s_i)), then the targets."""
    nets = state.nets

    def loss_fn(theta: jax.Array) -> jax.Array:
        action = policy(learner, theta, batch.obs)
        return -jnp.mean(q1(learner, nets.critic, batch.obs, action, batch.omega))

    loss, grads = jax.value_and_grad(loss_fn)(nets.actor)
    actor, actor_opt = adam_step(learner.hp.lr_actor, nets.actor, grads, nets.actor_opt)
    nets = polyak(nets.replace(actor=actor, actor_opt=actor_opt), learner.hp.tau)
    return state.replace(nets=nets, actor_loss=loss)


def make_td3_learner(
    name: str,
    spec: EnvSpec,
    hp: Hyperparameters,
    total_steps: int,
    episode_omega: Callable[[LearnerState, np.random.Generator, int], np.ndarray | None],
) -> Algorithm:
    """A TD3 (or, with DDPG's defaults, DDPG) learner with a critic on (s, a)."""
    learner = make_learner(spec, hp, total_steps, critic_takes_omega=False)
    return algorithm_record(
        name,
        learner,
        init=partial(init, learner),
        update=partial(update, learner),
        episode_omega=episode_omega,
    )


def make_td3(spec: EnvSpec, hp: Hyperparameters, total_steps: int) -> Algorithm:
    """TD3 at the reference ω (the env keeps its nominal parameters)."""
    return make_td3_learner("td3", spec, hp, total_steps, reference_omega)


def make_dr(spec: EnvSpec, hp: Hyperparameters, total_steps: int) -> Algorithm:
    """Domain randomisation: TD3 with ω ~ U(Ω) drawn for every episode (or every step with
    ``omega_per_step``: random forces in the setting of Appendix J)."""
    algorithm = make_td3_learner("dr", spec, hp, total_steps, partial(uniform_episode_omega, spec))
    if hp.omega_per_step:
        algorithm = dataclasses.replace(algorithm, step_omega=partial(uniform_step_omega, spec))
    return algorithm
