"""A user's off-policy learner, as tests/test_register_algorithm.py registers it: DDPG with
domain randomisation (one critic step and one actor step at every update, no target smoothing),
built from TD3's pieces (m2td3.algorithms.td3). Importing the module registers it as
``ddpg-dr``, so ``--algorithm custom_learner:ddpg-dr`` reaches it from the command line."""

from __future__ import annotations

from functools import partial

import jax

import m2td3
from m2td3.algorithms import Algorithm, Batch, EnvSpec, Hyperparameters, LearnerState, td3


def update(
    learner: td3.Learner,
    state: LearnerState,
    rows: jax.Array,
    step: jax.Array,
    last_episode_length: jax.Array,
) -> tuple[LearnerState, dict[str, jax.Array]]:
    """DDPG's update: the critic towards r + γ(1 - h)·Q'(s', μ'(s')), then the actor and the
    targets, at every step."""
    batch = Batch.from_rows(rows, learner.spec)
    key, k_actor = jax.random.split(state.key)
    next_action = td3.policy(learner, state.nets.actor_target, batch.next_obs)
    nets, critic_loss = td3.critic_step(learner, state.nets, batch, next_action, batch.omega)
    state = state.replace(nets=nets, key=key, critic_loss=critic_loss)
    state = td3.delayed_update(learner, state, batch, k_actor, last_episode_length)
    return state, {"critic_loss": state.critic_loss, "actor_loss": state.actor_loss}


def make_ddpg_dr(spec: EnvSpec, hp: Hyperparameters, total_steps: int) -> Algorithm:
    learner = td3.make_learner(spec, hp, total_steps, critic_takes_omega=False)
    return td3.algorithm_record(
        "ddpg-dr",
        learner,
        init=partial(td3.init, learner),
        update=partial(update, learner),
        episode_omega=partial(td3.uniform_episode_omega, spec),
    )


def make_wrong_policy(spec: EnvSpec, hp: Hyperparameters, total_steps: int) -> Algorithm:
    """A learner whose policy is not our Actor of ``hidden`` layers (one layer more)."""
    return make_ddpg_dr(spec, hp.replace(hidden=(*hp.hidden, 4)), total_steps)


def not_a_builder(spec: EnvSpec) -> Algorithm:
    raise AssertionError("never called: it takes one argument, not three")


m2td3.register_algorithm("ddpg-dr", make_ddpg_dr)
