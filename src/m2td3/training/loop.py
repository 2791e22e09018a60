"""The one off-policy training loop (seed Alg. 2) shared by every algorithm.

The loop owns the environments, the replay buffers, the host RNGs, checkpoints and logs; the
algorithm is only its pure functions (``act``, ``update``, ``on_episode_start``,
``episode_omega``). One seed and K seeds in lockstep run the same loop: the K environments are
one :class:`~m2td3.scenarios.vector.OmegaVectorEnv` (one ``step`` for all seeds, masked resets
for the seeds whose episode ended), and the learner calls (plain or ``vmap``-ped over stacked
states) live behind the small :class:`Learners` interface.
"""

from __future__ import annotations

import contextlib
import dataclasses
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol

import jax
import jax.numpy as jnp
import numpy as np

from m2td3.algorithms import ON_POLICY, Algorithm, LearnerState, make_algorithm
from m2td3.errors import M2TD3Error
from m2td3.run_folder import (
    RunFolder,
    RunLogger,
    TrainConfig,
    default_run_dir,
    exclusive,
    load_actor_params,
    load_state,
    save_state,
)
from m2td3.run_folder.files import all_finite
from m2td3.run_folder.tracking import SafeTracker
from m2td3.scenarios.spec import scenario_spec
from m2td3.scenarios.vector import OmegaVectorEnv
from m2td3.training.background import BackgroundEvaluator, EvaluateEvery
from m2td3.training.buffer import DeviceMirror, ReplayBuffer, device_buffer_wanted
from m2td3.training.common import (
    TrainResult,
    check_new_run_folder,
    episode_seed,
    finished_result,
    last_finite_checkpoint,
    open_run,
    save_checkpoint,
    stop_if_not_finite,
    write_summary,
)
from m2td3.training.interrupt import StepBoundary
from m2td3.training.progress import Progress
from m2td3.training.session import open_session, report_checkpoints

#: A callback at a checkpoint or log point: a read-only record of it -> "stop" or None.
Callback = Callable[[dict[str, Any]], str | None]

#: T_last before the first episode ends (Alg. 4 line 12; seed Appendix A).
FIRST_EPISODE_LENGTH = 1000


def build(config: TrainConfig) -> Algorithm:
    spec = scenario_spec(config.scenario)
    return make_algorithm(config.algorithm, spec, config.hyperparameters, config.steps)


@dataclass
class LoopState:
    """Host-side progress, saved as JSON with every full training state."""

    step: int = 0
    episode: int = 0
    last_episode_length: int = FIRST_EPISODE_LENGTH
    rng_state: dict[str, Any] | None = None
    wall_seconds: float = 0.0


# -- the learner states of one seed or of K seeds ------------------------------------------------
class Learners(Protocol):
    """The learner state(s) the loop drives, seen per seed k."""

    def act(self, obs: np.ndarray) -> np.ndarray:
        """μ_θ for every seed: obs (K, obs_dim) -> actions (K, action_dim)."""

    def update(self, rows: np.ndarray | jax.Array, step: int, lengths: np.ndarray) -> None:
        """One update of every seed: rows (K, batch, width), on the host or the device, and
        T_last per seed (K,)."""

    def state(self, k: int) -> LearnerState: ...
    def set_state(self, k: int, state: LearnerState) -> None: ...
    def metrics(self, k: int) -> dict[str, Any] | None:
        """Seed k's metrics of the last update (host values), None before the first."""


class OneSeed:
    def __init__(self, algorithm: Algorithm, state: LearnerState):
        self.algorithm, self.current = algorithm, state
        self.last: dict[str, jax.Array] | None = None

    def act(self, obs: np.ndarray) -> np.ndarray:
        return np.asarray(self.algorithm.act(self.current.nets.actor, obs))

    def update(self, rows: np.ndarray | jax.Array, step: int, lengths: np.ndarray) -> None:
        self.current, self.last = self.algorithm.update(
            self.current, rows[0], np.int32(step), lengths[0]
        )

    def state(self, k: int) -> LearnerState:
        return self.current

    def set_state(self, k: int, state: LearnerState) -> None:
        self.current = state

    def metrics(self, k: int) -> dict[str, Any] | None:
        return None if self.last is None else jax.device_get(self.last)


class SeedBatch:
    """K seeds' states stacked on a leading axis; one vmapped act and update for all."""

    def __init__(self, algorithm: Algorithm, states: list[LearnerState]):
        self.stacked = jax.tree.map(lambda *xs: jnp.stack(xs), *states)
        self._act = jax.jit(jax.vmap(algorithm.act))
        self._update = jax.jit(
            jax.vmap(algorithm.update, in_axes=(0, 0, None, 0)), donate_argnums=0
        )
        self.last: dict[str, jax.Array] | None = None

    def act(self, obs: np.ndarray) -> np.ndarray:
        return np.asarray(self._act(self.stacked.nets.actor, obs[:, None]))[:, 0]

    def update(self, rows: np.ndarray | jax.Array, step: int, lengths: np.ndarray) -> None:
        self.stacked, self.last = self._update(self.stacked, rows, np.int32(step), lengths)

    def state(self, k: int) -> LearnerState:
        return jax.tree.map(lambda x: x[k], self.stacked)

    def set_state(self, k: int, state: LearnerState) -> None:
        self.stacked = jax.tree.map(lambda all_, one: all_.at[k].set(one), self.stacked, state)

    def metrics(self, k: int) -> dict[str, Any] | None:
        if self.last is None:
            return None
        return {name: value[k] for name, value in jax.device_get(self.last).items()}


# -- one seed's share of the loop ----------------------------------------------------------------
class SeedRun:
    """One seed's replay buffer, host RNG, progress, checkpoints and logs, and the state of its
    sub-env's episode (the sub-env itself is a row of the driver's vector env)."""

    def __init__(
        self,
        config: TrainConfig,
        run: RunFolder,
        algorithm: Algorithm,
        resume: bool,
        stop_after: int | None,
        progress: bool,
        tracker: SafeTracker | None = None,
    ):
        self.config, self.run, self.algorithm = config, run, algorithm
        self.tracker = tracker  # an experiment tracker fed the log's scalars (--track)
        self.hp = hp = config.hyperparameters
        self.buffer = ReplayBuffer(min(hp.buffer_size, config.steps), algorithm.spec)
        state = algorithm.init(jax.random.PRNGKey(config.seed))
        if config.protagonist:  # td3-attack: the attacked policy, frozen
            state = state.replace(nets=state.nets.replace(actor=protagonist(config, algorithm)))
        self.rng = np.random.Generator(np.random.PCG64(np.random.SeedSequence([config.seed, 1])))
        self.loop = LoopState()
        if resume:
            saved = load_state(run, state, LoopState, self.buffer)
            if saved is not None:  # else: killed before the first state save
                state, self.loop = saved
                assert self.loop.rng_state is not None  # load_state checked it is PCG64's
                self.rng.bit_generator.state = self.loop.rng_state
            if 0 < self.buffer.size < self.buffer.capacity and self.buffer.cursor == 0:
                # an extended run's buffer grew (min(buffer_size, steps)): the old one held
                # every step without wrapping, so the next row goes after them
                self.buffer.cursor = self.buffer.size
        self.initial_state = state
        self.logger = RunLogger(
            run, resume_step=self.loop.step if resume else None, tracker=tracker
        )
        self.end = config.steps if stop_after is None else min(stop_after, config.steps)
        self.bar = Progress(config, self.loop.step) if progress else None
        max_action = np.full(algorithm.spec.action_dim, algorithm.spec.max_action, np.float32)
        self.low, self.high = -max_action, max_action  # the env's box (checked symmetric)
        self.returns: list[float] = []
        self.next_state_save = (self.loop.step // config.state_interval + 1) * config.state_interval
        self.stop_requested = False  # a callback answered "stop": end at the next episode end
        self.evaluator: BackgroundEvaluator | None = None  # --evaluate-every
        self.started = self.session_start = time.perf_counter()
        #: When the last step was taken: the rate leaves out the wait for the evaluation queue.
        self.ended: float | None = None
        self.started_step = self.loop.step
        self.window_time, self.window_step = self.started, self.loop.step
        self.in_episode = self.done = False
        self.obs: np.ndarray | None = None
        self.omega: np.ndarray | None = None
        self.episode_return, self.episode_length = 0.0, 0

    def learns_at(self, t: int) -> bool:
        """Whether step t learns: always (paper), or only after T_rand (official code, D1)."""
        return self.hp.learn_during_warmup or t > self.hp.start_steps

    def start_episode(self, state: LearnerState) -> tuple[LearnerState, np.ndarray | None, int]:
        """Alg. 2 lines 8-9 and 16-17: ω ~ α_t (and the method's episode-start work, e.g. the
        official refresh, which D1 skips during the warm-up); returns the state, the episode's ω
        (None: unchanged) and the reset seed of s ~ p⁰_ω, which the driver resets with."""
        first_step = self.loop.step + 1
        if self.algorithm.on_episode_start is not None and self.learns_at(first_step):
            state = self.algorithm.on_episode_start(state)
        omega = self.algorithm.episode_omega(state, self.rng, first_step)
        seed = episode_seed(self.config.seed, self.loop.episode, self.hp.reset_seed)
        return state, omega, seed

    def begin(self, obs: np.ndarray, omega: np.ndarray) -> None:
        """The first observation and the ω of the episode the driver has just reset."""
        self.obs, self.omega = obs, omega
        self.episode_return, self.episode_length = 0.0, 0
        self.in_episode, self.done = True, False

    def observed(self) -> tuple[np.ndarray, np.ndarray]:
        """This step's observation and ω (:meth:`begin` gave the episode's first)."""
        assert self.obs is not None and self.omega is not None, "begin() starts every episode"
        return self.obs, self.omega

    def behaviour_action(self, t: int, mean: np.ndarray | None) -> tuple[np.ndarray, np.ndarray]:
        """Eq. 10: (the action sent to the env, the action stored in the buffer)."""
        if t <= self.hp.start_steps:  # uniform actions during warm-up
            action = self.rng.uniform(self.low, self.high)
            return action, action
        assert mean is not None  # after the warm-up the policy acts
        std = self.hp.action_noise * self.algorithm.spec.max_action
        # Official code (D8): one scalar draw shared by every action dimension.
        noise_shape = () if self.hp.action_noise_shared else mean.shape
        drawn = mean + self.rng.normal(0.0, std, size=noise_shape)
        sent = np.clip(drawn, self.low, self.high)
        return sent, (sent if self.hp.store_clipped_action else drawn)  # official code: D7

    def record(
        self,
        t: int,
        stored: np.ndarray,
        next_obs: np.ndarray,
        reward: float,
        terminated: bool,
        truncated: bool,
    ) -> None:
        """Store the step the driver made (Alg. 2 lines 12-14)."""
        stored_terminal = terminated or (truncated and self.hp.timeout_is_terminal)
        self.buffer.add(self.obs, stored, reward, next_obs, float(stored_terminal), self.omega)
        self.obs = next_obs
        self.episode_return += float(reward)
        self.episode_length += 1
        self.loop.step = t
        self.done = terminated or truncated

    def sample_indices(self, t: int) -> np.ndarray | None:
        """The buffer rows of this step's mini-batch, or None when step t does not learn."""
        if not self.learns_at(t):
            return None
        if self.buffer.size < self.hp.batch_size:  # Alg. 2: learning starts with a mini-batch
            return None
        return self.buffer.sample_indices(self.rng, self.hp.batch_size)

    def checkpoint_due(self, t: int) -> bool:
        return t % self.config.checkpoint_interval == 0 or t == self.config.steps

    def save_checkpoint(self, t: int, state: LearnerState) -> None:
        save_checkpoint(
            self.run, self.run.policy(t), self.algorithm.actor_params(state), t, "policy"
        )
        if self.algorithm.adversary_params is not None:
            params = self.algorithm.adversary_params(state)
            save_checkpoint(self.run, self.run.adversary(t), params, t, "adversary")
        report_checkpoints(self.tracker, self.run, [self.run.policy(t), self.run.adversary(t)])

    def log_due(self, t: int) -> bool:
        return t % self.config.log_interval == 0

    def log_training(self, t: int, metrics: dict[str, Any]) -> dict[str, Any]:
        """Logs step t's update metrics with the window's rate; returns what it logged."""
        stop_if_not_finite(metrics, t, self.run)
        now = time.perf_counter()
        metrics = {
            **metrics,
            "steps_per_second": (t - self.window_step) / max(now - self.window_time, 1e-9),
        }
        self.window_time, self.window_step = now, t
        self.logger.log("train", t, metrics)
        if self.bar:
            self.bar.update(
                t, metrics["steps_per_second"], self.returns[-1] if self.returns else None
            )
        return metrics

    def call_back(
        self,
        callbacks: Sequence[Callback],
        t: int,
        checkpointed: bool,
        logged: dict[str, Any] | None,
    ) -> None:
        """The callbacks at a checkpoint and a log point of step t (after its files)."""
        for event, happened in (("checkpoint", checkpointed), ("log", logged is not None)):
            if not happened:
                continue
            info = {
                "event": event,
                "step": t,
                "total_steps": self.config.steps,
                "run_dir": self.run.root,
                "metrics": logged if event == "log" else {},
                "episode_returns": tuple(self.returns),
                "checkpoint": t if event == "checkpoint" else None,
            }
            if "stop" in [callback(info) for callback in callbacks]:
                self.stop_requested = True

    def end_episode(self, t: int) -> None:
        self.loop.episode += 1
        self.loop.last_episode_length = self.episode_length
        self.returns.append(self.episode_return)
        record = {"return": self.episode_return, "length": self.episode_length, "omega": self.omega}
        self.logger.log("episode", t, record)
        self.in_episode = False

    def state_save_due(self, t: int) -> bool:
        """At the end, and at the first episode end after every ``state_interval`` steps."""
        return t >= self.config.steps or (self.done and t >= self.next_state_save)

    def save_state(self, t: int, state: LearnerState) -> None:
        if not all_finite(state.nets):
            raise M2TD3Error(
                f"the learner's parameters are non-finite at step {t}; stopped without saving "
                f"({last_finite_checkpoint(self.run)})"
            )
        self.loop.rng_state = dict(self.rng.bit_generator.state)  # typed Mapping; a dict
        self.loop.wall_seconds += time.perf_counter() - self.started
        self.started = time.perf_counter()
        save_state(self.run, state, self.loop, self.buffer, flush_logs=self.logger.flush)
        self.next_state_save = (t // self.config.state_interval + 1) * self.config.state_interval

    def close(self) -> None:
        self.logger.close()
        if self.tracker is not None:
            self.tracker.close(finished=self.loop.step >= self.config.steps)
        if self.bar:
            self.bar.close()

    def result(self, state: LearnerState) -> TrainResult:
        loop = self.loop
        if loop.step >= self.config.steps and not self.run.finished():
            write_summary(
                self.run, steps=loop.step, episodes=loop.episode, wall_seconds=loop.wall_seconds
            )
        seconds = (self.ended or time.perf_counter()) - self.session_start
        rate = (loop.step - self.started_step) / max(seconds, 1e-9)
        return TrainResult(
            self.run.root, state, self.algorithm, loop.step, loop.episode, rate, self.returns
        )


def protagonist(config: TrainConfig, algorithm: Algorithm) -> jax.Array:
    """The flat actor vector of the checkpoint named by ``config.protagonist`` (RUN_DIR@STEP),
    which must be an existing run folder and one of its checkpoints."""
    run_dir, sep, step = config.protagonist.rpartition("@")
    if not sep or not step.isdigit() or not RunFolder(Path(run_dir)).is_run():
        raise M2TD3Error(
            f"protagonist {config.protagonist!r} must be RUN_DIR@STEP naming an existing run "
            "folder and one of its checkpoints"
        )
    run = RunFolder(Path(run_dir))
    (found,) = run.resolve_checkpoints(int(step))
    template = algorithm.actor_template()
    params = load_actor_params(run, found, template, "protagonist checkpoint")
    return algorithm.actor_vector(params)


# -- the loop -------------------------------------------------------------------------------------
def _start_episodes(runs: list[SeedRun], learners: Learners, envs: OmegaVectorEnv) -> None:
    """Reset the sub-envs of the seeds whose episode ended, in one masked reset (two when some
    keep their ω and others get a new one)."""
    starting = [k for k, run in enumerate(runs) if not run.in_episode]
    if not starting:
        return
    seeds: list[int | None] = [None] * len(runs)
    rows = envs.omega
    given = np.zeros(len(runs), bool)
    for k in starting:
        state, omega, seeds[k] = runs[k].start_episode(learners.state(k))
        learners.set_state(k, state)
        if omega is not None:
            rows[k], given[k] = omega, True
    mask = np.zeros(len(runs), bool)
    mask[starting] = True
    obs, info = None, None
    for part, options in (
        (mask & given, {"omega": rows}),
        (mask & ~given, {}),
    ):
        if part.any():
            obs, info = envs.reset(seed=seeds, options={**options, "reset_mask": part})
    assert obs is not None and info is not None  # the mask holds every starting seed
    for k in starting:
        runs[k].begin(obs[k], info["omega"][k])


def _drive(runs: list[SeedRun], learners: Learners, callbacks: Sequence[Callback] = ()) -> None:
    """Alg. 2 over the seeds in lockstep: act, step (one vector-env step for all seeds),
    update, then each seed's bookkeeping.

    On an accelerator the replay rows are mirrored there (:class:`DeviceMirror`): the
    mini-batches are gathered on the device, from the same indices, so results do not change."""
    t, end = runs[0].loop.step, runs[0].end
    hp = runs[0].hp
    step_omega = runs[0].algorithm.step_omega
    mirror = DeviceMirror([run.buffer for run in runs]) if device_buffer_wanted() else None
    envs = OmegaVectorEnv(len(runs), runs[0].config.scenario)
    try:
        with StepBoundary() as ctrl_c:  # Ctrl-C stops between two steps, never inside one
            while t < end:
                ctrl_c.check()
                _start_episodes(runs, learners, envs)
                t += 1
                means = (
                    learners.act(np.stack([run.observed()[0] for run in runs]))
                    if t > hp.start_steps
                    else None
                )
                sent, stored = zip(
                    *(
                        run.behaviour_action(t, None if means is None else means[k])
                        for k, run in enumerate(runs)
                    )
                )
                if step_omega is not None:  # RARL: the adversary picks this step's ω
                    for k, run in enumerate(runs):
                        run.omega = step_omega(learners.state(k), run.observed()[0], run.rng, t)
                    envs.set_omega(np.stack([run.observed()[1] for run in runs]))
                obs, rewards, terminated, truncated, _ = envs.step(
                    np.stack(sent).astype(np.float32)
                )
                for k, run in enumerate(runs):
                    run.record(t, stored[k], obs[k], rewards[k], terminated[k], truncated[k])
                indices = [run.sample_indices(t) for run in runs]
                learns = indices[0] is not None  # the seeds are in lockstep: all or none
                drawn = [i for i in indices if i is not None] if learns else None
                batch: np.ndarray | jax.Array | None = None
                if mirror is not None:  # None when the step does not learn
                    batch = mirror.store_and_sample(drawn)
                elif drawn is not None:
                    batch = np.stack([run.buffer.rows[i] for run, i in zip(runs, drawn)])
                if batch is not None:  # Alg. 2 lines 21-27
                    lengths = np.array([run.loop.last_episode_length for run in runs], np.int32)
                    learners.update(batch, t, lengths)
                stopping = False
                for k, run in enumerate(runs):
                    checkpointed = run.checkpoint_due(t)
                    if checkpointed:
                        run.save_checkpoint(t, learners.state(k))
                        if run.evaluator is not None:
                            run.evaluator.checkpoint_written(t)
                    logged = None
                    if run.log_due(t) and (metrics := learners.metrics(k)) is not None:
                        logged = run.log_training(t, metrics)
                    if run.evaluator is not None and (checkpointed or logged is not None):
                        run.evaluator.poll()  # the evaluation writes its own eval records
                    if run.done:
                        run.end_episode(t)
                    stop_now = run.stop_requested and run.done
                    if run.state_save_due(t) or stop_now:
                        run.save_state(t, learners.state(k))
                    stopping |= stop_now
                    if callbacks:
                        run.call_back(callbacks, t, checkpointed, logged)
                if stopping:
                    break
    finally:
        envs.close()


def train(
    config: TrainConfig,
    run_dir: Path | None = None,
    *,
    resume: bool = False,
    progress: bool = False,
    stop_after: int | None = None,
    callbacks: Sequence[Callback] = (),
    evaluate_every: EvaluateEvery | None = None,
    tags: Sequence[str] = (),
    track: dict[str, Any] | None = None,
    event: str | None = None,
    extend_from: int | None = None,
) -> TrainResult:
    """Train (or resume) one run; returns the final learner state. A finished run's resume
    changes nothing.

    ``stop_after`` ends the loop early at that step without finishing the run (used to
    simulate interruptions); the run stays resumable. ``evaluate_every`` evaluates checkpoints
    on the grid in a background process as they are written (:mod:`m2td3.training.background`).
    ``tags`` and ``track`` (``run_folder.tracking.check_tracking``'s settings) go to the run's
    provenance record, with this process's provenance as a session named ``event`` (default
    ``train`` or ``resume``). ``extend_from``: ``config`` is the run's own with a larger budget
    (``workflows.train.extended_config``), recorded in its folder before training on.
    """
    run = RunFolder(run_dir or default_run_dir(config.scenario, config.algorithm, config.seed))
    # a learner that cannot be built (a registered builder's bad result) fails before any folder
    # exists: no run folder holding only a config is left behind
    algorithm = None if config.algorithm in ON_POLICY else build(config)
    if not resume:
        check_new_run_folder(run)  # before the lock file would be created in it
    with exclusive(run.lock_file, "run folder"):
        if extend_from is not None:
            extend_run(run, config, extend_from)
            event = event or "extend"
        finished = open_run(run, config, resume)
        if finished:
            if algorithm is None:
                return finished_result(run, None, None)
            saved = load_state(run, algorithm.init(jax.random.PRNGKey(config.seed)), LoopState)
            return finished_result(run, None if saved is None else saved[0], algorithm)
        event = event or ("resume" if resume else "train")
        if algorithm is None:  # the on-policy learner (RARL-TRPO) has a loop of its own
            from m2td3.training.onpolicy import train_rarl_trpo

            tracker = open_session(run, config, event, tags=tags, track=track)
            return train_rarl_trpo(
                config, run, resume=resume, progress=progress, stop_after=stop_after,
                callbacks=callbacks, evaluate_every=evaluate_every, tracker=tracker,
            )  # fmt: skip
        details = {} if extend_from is None else {"extended_from": extend_from}
        tracker = open_session(run, config, event, tags=tags, track=track, **details)
        seed_run = SeedRun(config, run, algorithm, resume, stop_after, progress, tracker)
        if evaluate_every is not None:
            seed_run.evaluator = BackgroundEvaluator(run, evaluate_every, config.steps)
            if resume:  # a checkpoint whose evaluation was interrupted is evaluated now
                every, resumed_at = evaluate_every.every, seed_run.loop.step
                due = [s for s in run.policy_steps() if s % every == 0 or s == config.steps]
                # later checkpoints are written (and queued) again as the run goes on
                seed_run.evaluator.catch_up([s for s in due if s <= resumed_at])
        learners = OneSeed(algorithm, seed_run.initial_state)
        _train_together([seed_run], learners, callbacks)
        return seed_run.result(learners.state(0))


def extend_run(run: RunFolder, config: TrainConfig, old_steps: int) -> None:
    """Give the run in ``run`` the larger budget of ``config`` (its own config otherwise, which
    must be unedited): the new ``config.json`` and its hash in the manifest, and the run no
    longer finished. Its last full state (at the old budget's end) is where training goes on;
    the episode running at that step was cut there, so the extended run is not bit for bit a run
    trained to the new budget from the start."""
    from m2td3.run_folder import read_config, sha256_of, write_json
    from m2td3.run_folder.layout import CONFIG_KEY

    saved = read_config(run)  # refuses an edited config (its hash)
    if saved.steps != old_steps or saved.differences(config) != ["steps"]:
        raise M2TD3Error(f"cannot extend {run.root}: its config changed while it was checked")
    if not run.manifest_file.exists():
        raise M2TD3Error(
            f"cannot extend {run.root}: it has no checksum manifest; run `m2td3 verify "
            f"{run.root} --rebuild-manifest` first"
        )
    write_json(run.config, config.to_json())
    manifest = run.manifest()
    manifest[CONFIG_KEY] = sha256_of(run.config)  # the one sanctioned change of the config
    write_json(run.manifest_file, dict(sorted(manifest.items())))
    run.summary.unlink(missing_ok=True)  # rewritten when the new budget is reached


def _train_together(runs: list[SeedRun], learners: Learners, callbacks: Sequence[Callback]) -> None:
    """Drive the seeds to their end, then finish each one's background evaluation queue. The
    summaries are written before that wait, so a Ctrl-C during it leaves finished runs, and the
    steps it leaves unevaluated are named with the command that evaluates them."""
    try:
        _drive(runs, learners, callbacks)
        for run in runs:
            run.ended = time.perf_counter()
    except BaseException:
        for run in runs:
            if run.evaluator is not None:
                run.evaluator.stop()
        raise
    finally:
        for run in runs:
            run.close()
    for k, run in enumerate(runs):  # finished runs get their summary now, not after the wait
        run.result(learners.state(k))
    waiting = [run for run in runs if run.evaluator is not None]
    evaluators = [run.evaluator for run in runs if run.evaluator is not None]
    try:
        if len(evaluators) == 1:  # the queue is finished before train returns
            evaluators[0].poll(wait=True)
        elif evaluators:
            _finish_shared_queues(evaluators)
    except BaseException:
        for run, evaluator in zip(waiting, evaluators):
            _name_unevaluated(run)
            evaluator.stop()
        raise


#: How often the end of a several-seed training looks at its seeds' evaluation processes.
SHARED_POLL_SECONDS = 0.2


def _finish_shared_queues(evaluators: list[BackgroundEvaluator]) -> None:
    """Every seed's queue, one evaluation process at a time (they share one slot): each
    evaluator is polled in turn, so the one that finishes frees the slot for the next."""
    from m2td3.training.background import BUSY_LIMIT_SECONDS

    deadline = time.monotonic() + BUSY_LIMIT_SECONDS
    while any(e.current is not None or e.queue for e in evaluators):
        for evaluator in evaluators:
            evaluator.poll()
        if time.monotonic() > deadline and all(e.current is None for e in evaluators):
            for evaluator in evaluators:
                if evaluator.queue:
                    evaluator._give_up()
            return
        time.sleep(SHARED_POLL_SECONDS)


def _name_unevaluated(run: SeedRun) -> None:
    """The steps an interrupted wait leaves without their background evaluation, named with the
    command that evaluates them (it writes the same records)."""
    evaluator = run.evaluator
    assert evaluator is not None  # called for the runs that evaluate in the background
    running = [evaluator.current[0]] if evaluator.current is not None else []
    steps = running + list(evaluator.queue)
    if not steps:
        return
    s = evaluator.settings
    listed = ",".join(map(str, sorted(set(steps))))
    print(
        f"background evaluation of step {listed.replace(',', ', ')} of {run.run.root} not done "
        f"(interrupted); evaluate it with `m2td3 evaluate {run.run.root} --checkpoints {listed} "
        f"--points {s.points} --episodes {s.episodes} --seed {s.seed}`",
        file=sys.stderr,
    )


def train_seeds(
    config: TrainConfig,
    seeds: list[int],
    run_dirs: list[Path],
    *,
    progress: bool = False,
    callbacks: Sequence[Callback] = (),
    evaluate_every: EvaluateEvery | None = None,
    tags: Sequence[str] = (),
    tracks: Sequence[dict[str, Any] | None] | None = None,
) -> list[TrainResult]:
    """Train K independent seeds in one process: their K environments step together and
    their learner updates run as one ``vmap``-ped call (on a GPU, K seeds cost little more than
    one). Each seed's run folder is the one it would get if trained alone; resume a seed with
    ``train(..., resume=True)`` on its folder. Every folder is checked before any is created.

    ``callbacks`` see each seed's snapshots (their ``run_dir`` names the seed); a ``"stop"`` is
    refused in one line (the seeds step together and each can stop only at its own episode end).
    ``evaluate_every`` evaluates each seed's checkpoints in the background, one evaluation
    process at a time for all seeds: one learning curve per seed. ``tracks``: each seed's
    tracking settings (its own tracked run)."""
    if len(seeds) != len(run_dirs) or len(set(seeds)) != len(seeds):
        raise M2TD3Error("give one run folder per seed, and distinct seeds")
    if config.algorithm in ON_POLICY:
        raise M2TD3Error(f"{config.algorithm} is on-policy; train its seeds one at a time")
    folders = [RunFolder(d) for d in run_dirs]
    for folder in folders:
        check_new_run_folder(folder)
    tracks = list(tracks) if tracks is not None else [None] * len(seeds)
    with contextlib.ExitStack() as locks:
        for folder in folders:
            locks.enter_context(exclusive(folder.lock_file, "run folder"))
        runs, algorithm = [], None
        for seed, folder, track in zip(seeds, folders, tracks):
            seed_config = dataclasses.replace(config, seed=int(seed))
            open_run(folder, seed_config, resume=False)
            algorithm = build(seed_config)
            tracker = open_session(folder, seed_config, "train", tags=tags, track=track)
            runs.append(SeedRun(seed_config, folder, algorithm, False, None, False, tracker))
        if evaluate_every is not None:
            evaluators = []
            for run in runs:
                run.evaluator = BackgroundEvaluator(run.run, evaluate_every, config.steps)
                evaluators.append(run.evaluator)
            for evaluator in evaluators:  # one evaluation process at a time, for all seeds
                evaluator.may_start = lambda: all(e.current is None for e in evaluators)
        assert algorithm is not None  # off-policy (checked above)
        learners = SeedBatch(algorithm, [run.initial_state for run in runs])
        hooks = [_refusing_stop(callback) for callback in callbacks]
        _train_together(runs, learners, hooks)
        return [run.result(learners.state(k)) for k, run in enumerate(runs)]


def _refusing_stop(callback: Callback) -> Callback:
    """A callback of a several-seed run: ``"stop"`` is one line of error (the seeds step
    together, and a seed can stop only at its own episode end, where its state is saved)."""

    def hook(info: dict[str, Any]) -> str | None:
        answer = callback(info)
        if answer == "stop":
            raise M2TD3Error(
                f"a callback returned 'stop' at step {info['step']:,} of {info['run_dir']}: "
                "seeds trained together cannot stop early; each seed resumes from its latest "
                "full state (`m2td3 train --resume RUN`), or train the seeds one at a time"
            )
        return answer

    return hook
