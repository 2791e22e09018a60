"""Load a trained policy from a run folder as a plain function ``act(obs) -> action``."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import gymnasium as gym
import jax
import jax.numpy as jnp
import numpy as np

from m2td3.algorithms.networks import Actor
from m2td3.errors import M2TD3Error
from m2td3.scenarios import get_scenario
from m2td3.training.config import TrainConfig
from m2td3.training.loop import RunFiles, env_spec
from m2td3.training.storage import load_pytree, read_json

Policy = Callable[[np.ndarray], np.ndarray]


def policy_checkpoints(run_dir: Path) -> list[int]:
    """Steps at which the run saved its policy, ascending."""
    files = RunFiles(run_dir)
    if not files.root.is_dir():
        raise M2TD3Error(f"no run folder at {run_dir}")
    return files.policy_steps()


def load_policy(run_dir: Path, checkpoint: int | str = "last") -> Policy:
    """The deterministic policy μ_θ of a run at a checkpoint step (or ``"last"``).

    The returned function takes one observation or a batch and returns the action(s) as float32.
    """
    files = RunFiles(run_dir)
    config = TrainConfig.from_json(read_json(files.config, "run config"))
    steps = policy_checkpoints(run_dir)
    if not steps:
        raise M2TD3Error(f"run {run_dir} has no policy checkpoint yet")
    if checkpoint == "last":
        step = steps[-1]
    else:
        step = int(checkpoint)
        if step not in steps:
            raise M2TD3Error(
                f"run {run_dir} has no checkpoint at step {step}; available: "
                + ", ".join(map(str, steps))
            )
    env = gym.make(get_scenario(config.scenario).gym_id)
    spec = env_spec(env)
    env.close()
    actor = Actor(spec.action_dim, spec.max_action, tuple(config.hyperparameters.hidden))
    template = actor.init(jax.random.PRNGKey(0), jnp.zeros((1, spec.obs_dim), jnp.float32))
    params = load_pytree(files.policy(step), template, "policy checkpoint")
    forward = jax.jit(actor.apply)

    def act(obs: np.ndarray) -> np.ndarray:
        obs = np.asarray(obs, np.float32)
        if obs.shape[-1] != spec.obs_dim:
            raise M2TD3Error(f"observation must have {spec.obs_dim} entries, got {obs.shape[-1]}")
        single = obs.ndim == 1
        out = np.asarray(forward(params, obs[None] if single else obs))
        return out[0] if single else out

    act.step = step  # type: ignore[attr-defined]
    return act
