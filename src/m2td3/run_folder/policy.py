"""Trained policies (and force-setting adversaries) as plain functions ``act(obs) -> action``."""

from __future__ import annotations

import os
from collections.abc import Callable
from pathlib import Path
from typing import Any, Protocol, cast

import jax
import jax.numpy as jnp
import numpy as np

from m2td3.algorithms.networks import Actor
from m2td3.errors import M2TD3Error, NonFinite
from m2td3.run_folder.config import TrainConfig
from m2td3.run_folder.files import all_finite, load_pytree, read_json
from m2td3.run_folder.layout import RunFolder
from m2td3.scenarios.spec import env_spec, scenario_spec  # noqa: F401 (re-exported)

#: A policy as the evaluation sees it: a batch (or one) of observations -> action(s).
Policy = Callable[[np.ndarray], np.ndarray]


class WorkerPolicy(Protocol):
    """A :data:`Policy` an evaluation worker process can rebuild: ``worker_spec`` says how
    (a run's checkpoint or an external ``MODULE:ATTR``; ``m2td3.evaluation.engine``)."""

    worker_spec: dict[str, Any]

    def __call__(self, obs: np.ndarray, /) -> np.ndarray: ...


class CheckpointPolicy(WorkerPolicy, Protocol):
    """What :func:`load_policy` (and ``Run.policy``) returns: ``act(obs) -> action`` on one
    observation or a batch, with the checkpoint it was loaded from: ``act.step`` and the
    SHA-256 of its verified file, ``act.sha256``."""

    step: int
    sha256: str


class ForceAdversary(Protocol):
    """What :func:`load_adversary` returns: ``xi(obs) -> force``, with the SHA-256 of its
    verified file, ``xi.sha256``."""

    sha256: str

    def __call__(self, obs: np.ndarray, /) -> np.ndarray: ...


def read_config(run: RunFolder | str | os.PathLike[str]) -> TrainConfig:
    """The run's configuration; one that differs from the ``config.json`` recorded in the
    manifest when the run started is refused (the policy would be labelled, evaluated or
    resumed as another run)."""
    run = run if isinstance(run, RunFolder) else RunFolder(Path(run))
    if not run.root.is_dir():
        raise M2TD3Error(f"no run folder at {run.root}")
    data = read_json(run.config, "run config")
    if run.config_changed():
        try:
            hint = f": `{TrainConfig.from_json(data, str(run.config)).command_line()}`"
        except M2TD3Error:
            hint = ""
        raise M2TD3Error(
            f"{run.config} was changed after the run started (its SHA-256 differs from the one "
            f"in {run.manifest_file}); restore it, or start a new run with these settings in a "
            f"new folder{hint}"
        )
    return TrainConfig.from_json(data, str(run.config))


def _verified_params(path: Path, run: RunFolder, template: object, what: str) -> object:
    """A checkpoint's parameters into ``template``, its file verified against the manifest."""
    run.verify(path, what)
    params = load_pytree(path, template, what)
    if not all_finite(params):
        raise M2TD3Error(f"{what} {path} holds non-finite parameters; it cannot be used")
    return params


def _frozen_actor(
    path: Path, run: RunFolder, actor: Actor, obs_dim: int, what: str
) -> tuple[Callable, object]:
    # Shapes and dtypes only: initialising the weights would compile ~24 XLA programs (seconds,
    # in every evaluation worker) for values that the checkpoint replaces.
    observation = jnp.zeros((1, obs_dim), jnp.float32)
    template = jax.eval_shape(actor.init, jax.random.PRNGKey(0), observation)
    return jax.jit(actor.apply), _verified_params(path, run, template, what)


def checkpoint_actor(run: RunFolder, config: TrainConfig, step: int) -> tuple[Actor, object]:
    """The run's actor module (built from its config) and a checkpoint's verified parameters:
    what a JAX evaluation (the mjx backend's compiled loop) needs instead of a function."""
    spec = scenario_spec(config.scenario)
    actor = Actor(spec.action_dim, spec.max_action, tuple(config.hyperparameters.hidden))
    _, params = _frozen_actor(run.policy(step), run, actor, spec.obs_dim, "policy checkpoint")
    return actor, params


def _as_function(forward: Callable, params: object, obs_dim: int, what: str) -> Policy:
    # On the device once: numpy parameters would be copied there at every call (~40 µs of a
    # 64-row call's ~200 on CPU); the same values, so the same bits.
    params = jax.device_put(params)

    def act(obs: np.ndarray) -> np.ndarray:
        obs = np.asarray(obs, np.float32)
        if obs.shape[-1] != obs_dim:
            raise M2TD3Error(f"observation must have {obs_dim} entries, got {obs.shape[-1]}")
        single = obs.ndim == 1
        out = np.asarray(forward(params, obs[None] if single else obs))
        if not np.all(np.isfinite(out)):
            raise NonFinite(f"the {what} produced a non-finite action")
        return out[0] if single else out

    return act


def load_policy(
    run_dir: str | os.PathLike[str] | RunFolder, checkpoint: int | str = "last"
) -> CheckpointPolicy:
    """The deterministic policy μ_θ of a run at a checkpoint step (or ``"last"``), its file
    verified against the manifest. ``act.step`` and ``act.sha256`` name the checkpoint."""
    run = run_dir if isinstance(run_dir, RunFolder) else RunFolder(Path(run_dir))
    step_given = isinstance(checkpoint, int | np.integer) and not isinstance(checkpoint, bool)
    if checkpoint != "last" and not step_given and not str(checkpoint).isdigit():
        raise M2TD3Error(f"checkpoint takes last or a step (an integer), got {checkpoint!r}")
    config = read_config(run)
    (step,) = run.resolve_checkpoints("last" if checkpoint == "last" else int(checkpoint))
    if step > config.steps:
        raise M2TD3Error(
            f"policy checkpoint {run.policy(step)} is beyond the run's {config.steps:,} steps: "
            "this run did not write it; remove it"
        )
    spec = scenario_spec(config.scenario)
    path = run.policy(step)
    actor, params = checkpoint_actor(run, config, step)
    forward = jax.jit(actor.apply)
    act = cast(CheckpointPolicy, _as_function(forward, params, spec.obs_dim, f"policy {path}"))
    act.step = step
    act.sha256 = run.verify(path, "policy checkpoint")
    # How an evaluation worker process rebuilds this very policy (m2td3.evaluation.engine).
    act.worker_spec = {
        "kind": "run", "run": str(run.root.resolve()), "step": step, "sha256": act.sha256,
    }  # fmt: skip
    return act


def load_adversary(
    attack: RunFolder, step: int, hidden: tuple[int, ...], obs_dim: int, force_dim: int
) -> ForceAdversary:
    """A trained force adversary ξ: ``obs -> a ∈ [-1, 1]^force_dim``."""
    path = attack.adversary(step)
    actor = Actor(force_dim, 1.0, hidden)
    forward, params = _frozen_actor(path, attack, actor, obs_dim, "adversary checkpoint")
    act = cast(ForceAdversary, _as_function(forward, params, obs_dim, f"adversary {path}"))
    act.sha256 = attack.verify(path, "adversary checkpoint")
    return act


def load_actor_params(run: RunFolder, step: int, template: object, what: str) -> object:
    """A policy checkpoint's parameters into ``template`` (a frozen protagonist)."""
    return _verified_params(run.policy(step), run, template, what)
