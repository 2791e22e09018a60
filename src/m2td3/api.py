"""The public Python API: train a run, load it, evaluate its worst case (docs/api.md).

One of the two doors onto the workflows (``m2td3.workflows``); the command line is the other.
Both only translate arguments: training, evaluation and every check before them (memory,
settings, worker cap, cost gate, resume, divergence) are the same code from either door, and the
run folder (``m2td3.run_folder``) is read the same way. A run trained here is an ordinary run
folder: ``m2td3 evaluate``, ``m2td3 report`` and ``--resume`` work on it as on any other.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from types import MappingProxyType
from typing import TYPE_CHECKING, Any, Literal, overload

import numpy as np

from m2td3.algorithms import register_algorithm
from m2td3.errors import M2TD3Error, NamesOptions
from m2td3.run_folder import (
    RunFolder,
    TrainConfig,
    load_actor_params,
    load_policy,
    read_config,
    read_metrics,
    scenario_spec,
)
from m2td3.run_folder.request import DEFAULT_SEARCH_BUDGET, EvaluationRequest
from m2td3.run_folder.statistics import NAMES, NamedStatistics
from m2td3.scenarios.backends import REFERENCE_BACKEND, apart_suffix, evaluation_backends
from m2td3.scenarios.protocol import LEARNING_CURVE, PAPER

if TYPE_CHECKING:
    from m2td3.run_folder.grid import GridEvaluation
    from m2td3.run_folder.policy import CheckpointPolicy
    from m2td3.scenarios import Scenario

__all__ = [
    "Callback",
    "Run",
    "Snapshot",
    "WorstCase",
    "evaluate",
    "load_run",
    "register_algorithm",
    "train",
]

#: What ``Run.policy``, ``Run.params`` and ``Run.evaluate`` take: a checkpoint step or ``"last"``.
Checkpoint = int | Literal["last"]

#: What a callback may return: ``"stop"`` ends the run early (resumable), ``None`` goes on.
STOP = "stop"

def metric_kinds() -> tuple[str, ...]:
    """The kinds of record in a run's ``metrics.jsonl`` (docs/run-folder.md): ``eval`` for the
    reference physics, ``eval-<backend>`` for a backend whose results are kept apart
    (``eval-mjx``)."""
    evaluations = dict.fromkeys(f"eval{apart_suffix(name)}" for name in evaluation_backends())
    return ("train", "episode", *evaluations)


# -- the worst-case record -----------------------------------------------------------------------
@dataclass(frozen=True)
class WorstCase(NamedStatistics):
    """The worst case of one policy on one scenario's grid of Ω (docs/evaluation.md).

    ``worst`` is R_worst (the minimum over the grid of the mean return at each point),
    ``average`` R_average, ``reference`` R_ref (at the model's nominal parameters);
    ``statistics`` holds every grid statistic by name, these three and any added to the table
    (docs/architecture.md, "Adding a statistic"); ``worst_omega`` the grid point of R_worst,
    by parameter name. ``grid`` holds every episode's
    return (``grid.returns``, rows in grid order) and saves itself with ``grid.save(path)``;
    every ``WorstCase`` has one (:meth:`from_grid`).
    """

    scenario: str
    statistics: dict[str, float]
    worst_omega: dict[str, float]
    points_per_dim: int
    episodes: int
    seed: int
    #: The checkpoint step evaluated (None: a policy function given to :func:`evaluate`).
    step: int | None = None
    grid: GridEvaluation = field(kw_only=True, repr=False, compare=False)

    @classmethod
    def from_grid(cls, grid: GridEvaluation, step: int | None = None) -> WorstCase:
        from m2td3.scenarios import get_scenario

        names = get_scenario(grid.scenario).uncertainty_set.names
        omega = {name: float(value) for name, value in zip(names, grid.worst_omega)}
        return cls(
            scenario=grid.scenario,
            statistics=grid.statistics(),
            worst_omega=omega,
            points_per_dim=int(grid.points_per_dim),
            episodes=grid.episodes,
            seed=int(grid.seed),
            step=step,
            grid=grid,
        )

    def as_dict(self) -> dict[str, Any]:
        """The record as plain JSON-ready values (without the per-episode grid)."""
        return {
            "scenario": self.scenario,
            **{name: self.statistics[name] for name in NAMES},
            "worst_omega": dict(self.worst_omega),
            "points_per_dim": self.points_per_dim,
            "episodes": self.episodes,
            "seed": self.seed,
            "step": self.step,
            # None: the full protocol (every episode); else how the adaptive evaluation ran
            # (δ, the bound, episodes run of the full count, R_average's standard error)
            "adaptive": _adaptive_summary(self.grid.adaptive),
        }


def _adaptive_summary(adaptive: Mapping[str, Any] | None) -> dict[str, Any] | None:
    keys = ("delta", "bound", "episodes_run", "episodes_full", "saved", "average_se")
    if adaptive is None:
        return None
    return {key: _read_only(adaptive[key]) for key in keys if key in adaptive}


def evaluate(
    policy_fn: Callable[[np.ndarray], np.ndarray],
    scenario: str | Scenario,
    *,
    points: int = PAPER.points_per_dim,
    episodes: int = PAPER.episodes,
    seed: int = PAPER.seed,
    workers: int | None = None,
    progress: bool = False,
    yes: bool = False,
    oversubscribe: bool = False,
    adaptive: bool | float = False,
) -> WorstCase:
    """The worst case of any policy ``policy_fn(obs_batch) -> action_batch`` on ``scenario`` (a
    name, or a ``Scenario`` of your own: docs/scenarios.md).

    The protocol is the paper's: ``points`` grid values per dimension of Ω, ``episodes``
    deterministic episodes per point (seeded from ``seed``), up to 1000 steps each. The function
    is called on batches of observations, shape ``(n, obs_dim)``, and must return ``(n,
    action_dim)`` finite actions; anything else is one :class:`m2td3.M2TD3Error` line. Nothing is
    written to disk (``result.grid.save(path)`` does). The checks are the command line's: more
    ``workers`` than cores are capped at the cores (``oversubscribe=True`` starts them all), and
    an evaluation estimated to take over a day needs ``yes=True``. ``adaptive=True`` (or a δ
    such as ``0.01``) spends the episodes where the minimum can be (docs/evaluation.md):
    ``worst`` and ``worst_omega`` are the full protocol's unless a bound failed, ``average`` is
    estimated (its standard error in ``result.grid.adaptive``).
    """
    from m2td3.workflows.external import evaluate_function

    request = EvaluationRequest.build(
        points=points, episodes=episodes, seed=seed, workers=workers, adaptive=adaptive
    )
    grid = evaluate_function(
        policy_fn, scenario, request, progress=progress, yes=yes, oversubscribe=oversubscribe
    )
    return WorstCase.from_grid(grid)


# -- callbacks -----------------------------------------------------------------------------------
@dataclass(frozen=True)
class Snapshot:
    """What a callback sees at a checkpoint or a log point: read-only copies, taken after the
    step's checkpoint, log record and state save were written.

    ``event`` is ``"checkpoint"`` (a policy checkpoint was just saved, ``checkpoint`` is its
    step) or ``"log"`` (a training log record, ``metrics``, was just written). The arrays in
    ``metrics`` are read-only NumPy copies; nothing a callback does reaches the learner, its
    random number generators or the replay buffer, so a run with callbacks that return ``None``
    is bit-for-bit the run without them.
    """

    event: Literal["checkpoint", "log"]
    step: int
    total_steps: int
    run_dir: Path
    metrics: Mapping[str, Any] = field(default_factory=lambda: MappingProxyType({}))
    episode_returns: tuple[float, ...] = ()
    checkpoint: int | None = None

    def policy(self) -> CheckpointPolicy:
        """The policy of this snapshot's checkpoint (or the latest one at a log point), loaded
        from its verified file."""
        return load_policy(self.run_dir, "last" if self.checkpoint is None else self.checkpoint)


#: A callback: ``callback(snapshot) -> "stop" | None``.
Callback = Callable[[Snapshot], str | None]


def _read_only(value: Any) -> Any:
    array = np.array(value, copy=True)
    if array.ndim == 0:
        return array.item()
    array.setflags(write=False)
    return array


def snapshot_from_hook(info: Mapping[str, Any]) -> Snapshot:
    """The public :class:`Snapshot` from what the loop's hook passes (see :func:`as_hook`)."""
    event = info.get("event")
    if event not in ("checkpoint", "log"):
        raise M2TD3Error(f"training hook: unknown event {event!r} (expected checkpoint or log)")
    metrics = info.get("metrics") or {}
    returns = info.get("episode_returns") or ()
    checkpoint = info.get("checkpoint")
    return Snapshot(
        event=event,
        step=int(info["step"]),
        total_steps=int(info["total_steps"]),
        run_dir=Path(info["run_dir"]),
        metrics=MappingProxyType({str(k): _read_only(v) for k, v in metrics.items()}),
        episode_returns=tuple(float(r) for r in returns),
        checkpoint=None if checkpoint is None else int(checkpoint),
    )


def as_hook(callback: Callback) -> Callable[[Mapping[str, Any]], str | None]:
    """The user's ``callback(Snapshot)`` as the loop's hook ``hook(info) -> "stop" | None``:
    the snapshot is built from copies, and any answer but ``"stop"`` or ``None`` is one error."""
    if not callable(callback):
        raise M2TD3Error(f"callbacks must be functions snapshot -> 'stop' | None, got {callback!r}")

    def hook(info: Mapping[str, Any]) -> str | None:
        answer = callback(snapshot_from_hook(info))
        if answer is None or answer == STOP:
            return answer
        name = getattr(callback, "__qualname__", repr(callback))
        raise M2TD3Error(f"callback {name} returned {answer!r}; return 'stop' or None")

    return hook


def _listed(callbacks: Any) -> Any:
    """Callbacks as the provenance records them, without consuming an iterator."""
    return list(callbacks) if isinstance(callbacks, list | tuple) else repr(callbacks)


def _hooks(callbacks: Iterable[Callback]) -> list[Callable[[Mapping[str, Any]], str | None]]:
    """The callbacks as the training loop's hooks, checked before any folder is created."""
    if callable(callbacks) or isinstance(callbacks, str | bytes):
        raise M2TD3Error(
            f"callbacks takes a list of functions snapshot -> 'stop' | None, got {callbacks!r}"
        )
    return [as_hook(c) for c in callbacks]


# -- runs ----------------------------------------------------------------------------------------
class Run:
    """A run folder (trained or being trained) seen from Python.

    ``path`` is the folder; ``config`` its :class:`~m2td3.run_folder.TrainConfig`. A ``Run`` holds
    no state of its own: every method reads the folder, so it stays right while another process
    trains or evaluates the same run.
    """

    def __init__(self, path: str | os.PathLike[str]):
        self.folder = RunFolder(Path(path))
        self._config: TrainConfig | None = None

    @property
    def path(self) -> Path:
        return self.folder.root

    def __fspath__(self) -> str:
        return str(self.path)

    def __repr__(self) -> str:
        return f"Run({str(self.path)!r})"

    def __eq__(self, other: object) -> bool:
        return isinstance(other, Run) and self.path.resolve() == other.path.resolve()

    def __hash__(self) -> int:
        return hash(self.path.resolve())

    @property
    def config(self) -> TrainConfig:
        """The run's saved configuration (``config.json``)."""
        if self._config is None:
            self._config = read_config(self.folder)
        return self._config

    @property
    def checkpoints(self) -> list[int]:
        """The steps of the saved policy checkpoints, ascending."""
        return self.folder.policy_steps()

    @property
    def finished(self) -> bool:
        """Whether training reached ``config.steps`` (``summary.json`` was written)."""
        return self.folder.finished()

    def metrics(self, kind: str | None = None) -> list[dict[str, Any]]:
        """The training log's records of one kind (``"train"``, ``"episode"``, ``"eval"``,
        ``"eval-mjx"``; None: all); another kind is one line naming these."""
        kinds = metric_kinds()
        if kind is not None and kind not in kinds:
            raise M2TD3Error(
                f"metrics kind {kind!r} is not one of {', '.join(map(repr, kinds))} "
                "(or None: every record)"
            )
        return read_metrics(self.folder, kind)

    def policy(self, checkpoint: Checkpoint = "last") -> CheckpointPolicy:
        """The deterministic policy μ_θ at ``checkpoint``: ``act(obs) -> action`` on one
        observation or a batch, its file verified (``act.step``, ``act.sha256``)."""
        return load_policy(self.folder, checkpoint)

    def params(self, checkpoint: Checkpoint = "last") -> Any:
        """The policy network's parameters at ``checkpoint`` as a Flax pytree, the one
        ``m2td3.algorithms.networks.Actor(action_dim, max_action, hidden).apply`` takes, e.g.
        to fine-tune it or to load it into another framework."""
        import jax
        import jax.numpy as jnp

        from m2td3.algorithms.networks import Actor

        config = self.config
        (step,) = self.folder.resolve_checkpoints(
            "last" if checkpoint == "last" else int(checkpoint)
        )
        spec = scenario_spec(config.scenario)
        actor = Actor(spec.action_dim, spec.max_action, tuple(config.hyperparameters.hidden))
        template = actor.init(jax.random.PRNGKey(0), jnp.zeros((1, spec.obs_dim), jnp.float32))
        return load_actor_params(self.folder, step, template, "policy checkpoint")

    def learner_state(self) -> tuple[Any, Any]:
        """``(algorithm, state)``: the learner of the latest full training state, all of its
        networks (actor, twin critics, their targets and Adam states as flat vectors in
        ``state.nets``, and the candidates ω̂_k of the M2TD3 family) with the algorithm's pure
        functions to use them (``algorithm.actor_params(state)``, ``algorithm.q1(...)``).
        Off-policy algorithms only."""
        import jax

        from m2td3.algorithms import ON_POLICY, make_algorithm
        from m2td3.run_folder import load_state
        from m2td3.training.loop import LoopState

        config = self.config
        if config.algorithm in ON_POLICY:
            raise M2TD3Error(f"learner_state: {config.algorithm} is on-policy; use params()")
        spec = scenario_spec(config.scenario)
        algorithm = make_algorithm(config.algorithm, spec, config.hyperparameters, config.steps)
        saved = load_state(self.folder, algorithm.init(jax.random.PRNGKey(config.seed)), LoopState)
        if saved is None:
            raise M2TD3Error(f"run {self.path} has no full training state saved yet")
        return algorithm, saved[0]

    def evaluate(
        self,
        *,
        points: int = PAPER.points_per_dim,
        episodes: int = PAPER.episodes,
        seed: int = PAPER.seed,
        checkpoints: Literal["last", "all"] | int | list[int] = "last",
        workers: int | None = None,
        search: bool = False,
        search_budget: int = DEFAULT_SEARCH_BUDGET,
        progress: bool = False,
        yes: bool = False,
        oversubscribe: bool = False,
        adaptive: bool | float = False,
        backend: str = REFERENCE_BACKEND,
    ) -> WorstCase:
        """Evaluate checkpoints on the grid of Ω (what ``m2td3 evaluate RUN`` does, results
        cached in the run's ``evaluation/`` folder, so ``m2td3 report`` reads them) and return
        the worst case of the last one chosen. ``checkpoints="all"`` also evaluates every
        earlier checkpoint: the learning curve of the report. ``yes``, ``oversubscribe`` and
        ``adaptive`` are as in :func:`evaluate` (a cached full evaluation answers an adaptive
        request and is never replaced by one). ``backend``: one of
        ``m2td3.scenarios.backends.evaluation_backends()``; ``"mjx"`` runs the episodes on MJX
        physics (approximate; results in ``evaluation-mjx/``, docs/scenarios.md)."""
        from m2td3.run_folder.grid import GridEvaluation
        from m2td3.run_folder.provenance import set_invocation
        from m2td3.workflows.evaluate import evaluate_run_folders

        set_invocation(api="m2td3.Run.evaluate", arguments={  # the grids' provenance
            "run": str(self.path), "points": points, "episodes": episodes, "seed": seed,
            "checkpoints": checkpoints, "adaptive": adaptive, "backend": backend})  # fmt: skip
        [(_, summary)] = evaluate_run_folders(  # the request built as the command line's
            [self.path], checkpoints, backend=backend, progress=progress, yes=yes,
            oversubscribe=oversubscribe, points=points, episodes=episodes, seed=seed,
            workers=workers, search=search, search_budget=search_budget, adaptive=adaptive,
        )  # fmt: skip
        step = summary.last.step
        grid = self.folder.on_backend(backend).grid(step)
        return WorstCase.from_grid(GridEvaluation.load(grid), step)

    def resume(
        self,
        *,
        callbacks: Iterable[Callback] = (),
        progress: bool = False,
        steps: int | None = None,
        tags: Sequence[str] = (),
    ) -> Run:
        """Continue the run from its latest full training state up to ``config.steps`` (an
        interrupted run, or one a callback stopped early). A finished run is left unchanged.
        The result equals the uninterrupted run's. ``steps`` above the recorded budget extends
        the run to it, where no schedule depends on the budget (else one line says which
        does; docs/api.md). ``tags`` are added to the run's."""
        from m2td3.run_folder.provenance import set_invocation
        from m2td3.workflows.train import resume

        set_invocation(api="m2td3.Run.resume", arguments={"run": str(self.path), "steps": steps,
                       "tags": tags, "callbacks": _listed(callbacks)})  # fmt: skip
        resume(self.path, given={"steps": steps}, progress=progress, callbacks=_hooks(callbacks),
               tags=tags)  # fmt: skip
        self._config = None  # an extension changed the budget
        return self


def load_run(path: str | os.PathLike[str]) -> Run:
    """The run in folder ``path`` (one line of error when it holds no run)."""
    run = Run(path)
    if not run.path.is_dir():
        raise M2TD3Error(f"no run folder at {run.path}")
    if not run.folder.is_run():
        raise M2TD3Error(f"{run.path} holds no run (no config.json)")
    run.config  # noqa: B018 -- read and validate the config now, not at first use
    return run


@overload
def train(
    scenario: str | Scenario,
    algorithm: str = ...,
    *,
    steps: int,
    seed: int = ...,
    seeds: None = ...,
    preset: str = ...,
    run_dir: str | os.PathLike[str] | None = ...,
    callbacks: Iterable[Callback] = ...,
    checkpoint_interval: int | None = ...,
    state_interval: int | None = ...,
    log_interval: int = ...,
    evaluate_every: int | None = ...,
    eval_points: int = ...,
    eval_episodes: int = ...,
    progress: bool = ...,
    tags: Sequence[str] = ...,
    track: Literal["wandb", "mlflow"] | None = ...,
    tracking_uri: str | os.PathLike[str] | None = ...,
    **hyperparameters: Any,
) -> Run: ...


@overload
def train(
    scenario: str | Scenario,
    algorithm: str = ...,
    *,
    steps: int,
    seed: int = ...,
    seeds: str | Sequence[int],
    preset: str = ...,
    run_dir: str | os.PathLike[str] | None = ...,
    callbacks: Iterable[Callback] = ...,
    checkpoint_interval: int | None = ...,
    state_interval: int | None = ...,
    log_interval: int = ...,
    evaluate_every: int | None = ...,
    eval_points: int = ...,
    eval_episodes: int = ...,
    progress: bool = ...,
    tags: Sequence[str] = ...,
    track: Literal["wandb", "mlflow"] | None = ...,
    tracking_uri: str | os.PathLike[str] | None = ...,
    **hyperparameters: Any,
) -> list[Run]: ...


def train(
    scenario: str | Scenario,
    algorithm: str = "m2td3",
    *,
    steps: int,
    seed: int = 0,
    seeds: str | Sequence[int] | None = None,
    preset: str = "paper",
    run_dir: str | os.PathLike[str] | None = None,
    callbacks: Iterable[Callback] = (),
    checkpoint_interval: int | None = None,
    state_interval: int | None = None,
    log_interval: int = 1000,
    evaluate_every: int | None = None,
    eval_points: int = LEARNING_CURVE.points_per_dim,
    eval_episodes: int = LEARNING_CURVE.episodes,
    progress: bool = False,
    tags: Sequence[str] = (),
    track: Literal["wandb", "mlflow"] | None = None,
    tracking_uri: str | os.PathLike[str] | None = None,
    **hyperparameters: Any,
) -> Run | list[Run]:
    """Train ``algorithm`` on ``scenario`` for ``steps`` environment steps and return the run.
    ``scenario`` is a name (ours, or one registered with :func:`m2td3.register_scenario`) or a
    ``Scenario`` of your own, whose definition the run records (docs/scenarios.md).

    ``preset`` picks the hyperparameter preset (``"paper"``, ``"official-code"``); keyword
    arguments beyond the named ones override its hyperparameters (``hidden=(64, 64)``,
    ``start_steps=200``; docs/algorithms.md lists them). The run goes to ``run_dir`` (a new or
    empty folder; default ``runs/<scenario>__<algorithm>__s<seed>__<time>``). A checkpoint is
    saved every ``checkpoint_interval`` steps (default: the scenario's). ``callbacks`` are
    called at every checkpoint and log point with a read-only :class:`Snapshot`; one that
    returns ``"stop"`` ends the run at the next episode end (a full state is saved there), left
    unfinished and resumable with :meth:`Run.resume`.

    ``evaluate_every=N`` evaluates every N-th checkpoint step on the grid (``eval_points`` per
    dimension, ``eval_episodes`` per point) in a background process while the run trains: the
    learning curve, in ``Run.metrics("eval")``. ``seeds=[0, 1, 2]`` (or ``"0-2"``) trains
    several seeds in one process, their updates batched by vmap, and returns one run each (in
    ``run_dir`` when given); with ``evaluate_every`` each seed gets its learning curve, and
    ``callbacks`` see every seed's snapshots (``snapshot.run_dir`` names the seed; a ``"stop"``
    is refused there, as the seeds step together). The checks are the command line's, before
    any folder exists: a run whose replay buffer cannot fit in memory is refused, and a run
    that diverges is named with its step and its last finite checkpoint.

    ``tags`` label the run (``m2td3 show``); ``track="wandb"`` or ``"mlflow"`` also sends every
    metric, evaluation, the config, the tags and the checkpoints' SHA-256 to that tracker
    (``tracking_uri``: MLflow's tracking URI, default ``mlruns/``, or W&B's folder; docs/api.md).
    How the run was made (this call, the versions, the git commit, the machine) is recorded in
    its ``provenance.json``.
    """
    from m2td3.run_folder.provenance import set_invocation
    from m2td3.workflows import train as workflow

    set_invocation(api="m2td3.train", arguments={
        "scenario": scenario if isinstance(scenario, str) else getattr(scenario, "name", scenario),
        "algorithm": algorithm, "steps": steps, "seed": seed, "seeds": seeds, "preset": preset,
        "run_dir": run_dir, "callbacks": _listed(callbacks),
        "checkpoint_interval": checkpoint_interval, "state_interval": state_interval,
        "log_interval": log_interval, "evaluate_every": evaluate_every,
        "eval_points": eval_points, "eval_episodes": eval_episodes, "tags": tags, "track": track,
        "tracking_uri": tracking_uri, **hyperparameters,
    })  # fmt: skip
    tracked: dict[str, Any] = {"tags": tags, "track": track, "tracking_uri": tracking_uri}

    config = TrainConfig.create(
        scenario,
        algorithm,
        seed=seed,
        preset=preset,
        steps=steps,
        checkpoint_interval=checkpoint_interval,
        state_interval=state_interval,
        log_interval=log_interval,
        overrides=hyperparameters,
    )
    hooks = _hooks(callbacks)  # before any folder is created
    if seeds is not None:
        if seed != 0:  # the command line's refusal, in this door's words
            raise NamesOptions(workflow.SEED_OR_SEEDS)
        chosen = workflow.as_seeds(seeds, argument="seeds")  # refusals name this argument
        trained = workflow.train_several(
            config, chosen, run_dir, progress=progress, callbacks=hooks,
            evaluate_every=evaluate_every, eval_points=eval_points, eval_episodes=eval_episodes,
            argument="seeds", **tracked,
        )  # fmt: skip
        return [Run(result.run_dir) for result in trained]
    result = workflow.train(
        config, run_dir, progress=progress, callbacks=hooks, evaluate_every=evaluate_every,
        eval_points=eval_points, eval_episodes=eval_episodes, **tracked,
    )  # fmt: skip
    return Run(result.run_dir)
