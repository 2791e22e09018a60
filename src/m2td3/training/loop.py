"""The one off-policy training loop (seed Alg. 2) shared by every algorithm.

The loop owns the environment, the replay buffer, the host RNG, checkpoints and logs; the
algorithm is only its pure functions (``act``, ``update``, ``begin_episode``, ``episode_omega``).
"""

from __future__ import annotations

import dataclasses
import math
import shutil
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import gymnasium as gym
import jax
import jax.numpy as jnp
import numpy as np

from m2td3.algorithms import ON_POLICY, Algorithm, EnvSpec, LearnerState, make_algorithm
from m2td3.algorithms.learner import identity
from m2td3.errors import M2TD3Error
from m2td3.scenarios import get_scenario
from m2td3.scenarios.env import UncertainEnv
from m2td3.training.buffer import ReplayBuffer
from m2td3.training.config import TrainConfig
from m2td3.training.logger import RunLogger
from m2td3.training.storage import (
    atomic_write,
    load_pytree,
    read_json,
    save_pytree,
    write_json,
)

#: T_last before the first episode ends (Alg. 4 line 12; seed Appendix A).
FIRST_EPISODE_LENGTH = 1000


def env_spec(env: gym.Env) -> EnvSpec:
    base: UncertainEnv = env.unwrapped
    space = env.action_space
    if not (np.all(space.high == space.high.flat[0]) and np.all(space.low == -space.high)):
        raise M2TD3Error("the action space must be a symmetric box with one bound for every entry")
    omega = base.uncertainty_set
    return EnvSpec(
        obs_dim=int(np.prod(env.observation_space.shape)),
        action_dim=int(np.prod(space.shape)),
        max_action=float(space.high.flat[0]),
        omega_low=omega.low,
        omega_high=omega.high,
        omega_reference=omega.reference,
    )


def build(config: TrainConfig) -> tuple[gym.Env, Algorithm]:
    env = gym.make(get_scenario(config.scenario).gym_id)
    algorithm = make_algorithm(
        config.algorithm, env_spec(env), config.hyperparameters, config.steps
    )
    return env, algorithm


def default_run_dir(config: TrainConfig, root: Path = Path("runs")) -> Path:
    stamp = time.strftime("%Y%m%d-%H%M%S")
    return Path(root) / f"{config.scenario}__{config.algorithm}__s{config.seed}__{stamp}"


def episode_seed(seed: int, episode: int) -> int:
    """Each episode's env reset seed, derived so a resumed run needs no env RNG state."""
    return int(np.random.SeedSequence([seed, episode]).generate_state(1)[0])


@dataclass
class LoopState:
    """Host-side progress, saved as JSON with every full training state."""

    step: int = 0
    episode: int = 0
    last_episode_length: int = FIRST_EPISODE_LENGTH
    rng_state: dict[str, Any] | None = None
    wall_seconds: float = 0.0


@dataclass
class TrainResult:
    run_dir: Path
    state: LearnerState
    algorithm: Algorithm
    steps: int
    episodes: int
    steps_per_second: float
    episode_returns: list[float]


class RunFiles:
    """The layout of a run folder (DESIGN.md)."""

    def __init__(self, run_dir: Path):
        self.root = Path(run_dir)
        self.config = self.root / "config.json"
        self.checkpoints = self.root / "checkpoints"
        self.latest_state = self.checkpoints / "state_latest.json"
        self.summary = self.root / "summary.json"

    def policy(self, step: int) -> Path:
        return self.checkpoints / f"policy_{step:09d}.msgpack"

    def adversary(self, step: int) -> Path:
        return self.checkpoints / f"adversary_{step:09d}.msgpack"

    def policy_steps(self) -> list[int]:
        return sorted(int(p.stem.split("_")[1]) for p in self.checkpoints.glob("policy_*.msgpack"))

    def state_dir(self, step: int) -> Path:
        return self.checkpoints / f"state_{step:09d}"


def save_state(files: RunFiles, state: Any, loop: Any, buffer: ReplayBuffer | None = None) -> None:
    """Write a full training state into its own folder, then point ``state_latest.json`` at it
    (one atomic rename), then remove older state folders: a kill at any moment leaves one
    complete state to resume from. ``loop`` is a dataclass of host-side progress."""
    folder = files.state_dir(loop.step)
    folder.mkdir(parents=True, exist_ok=True)
    save_pytree(folder / "learner.msgpack", state)
    if buffer is not None:
        atomic_write(folder / "buffer.npz", buffer.save)
    write_json(folder / "loop.json", dataclasses.asdict(loop))
    write_json(files.latest_state, {"step": loop.step, "folder": folder.name})
    for old in files.checkpoints.glob("state_*"):
        if old.is_dir() and old != folder:
            shutil.rmtree(old, ignore_errors=True)


def _load_state(
    files: RunFiles, algorithm: Algorithm, buffer: ReplayBuffer, template: LearnerState
):
    pointer = read_json(files.latest_state, "training state pointer (nothing to resume)")
    folder = files.checkpoints / pointer["folder"]
    state = load_pytree(folder / "learner.msgpack", template, "learner state")
    try:
        buffer.load(folder / "buffer.npz")
    except (FileNotFoundError, ValueError, KeyError, OSError) as error:
        raise M2TD3Error(f"corrupt or missing replay buffer in {folder}: {error}") from None
    loop = LoopState(**read_json(folder / "loop.json", "loop state"))
    return state, loop


def _check_finite(metrics: dict[str, Any], step: int, files: RunFiles) -> None:
    for name in ("critic_loss", "actor_loss"):
        value = float(metrics[name])
        if not math.isfinite(value):
            raise M2TD3Error(
                f"{name} is {value} at step {step}; stopped. The last good checkpoint is kept in "
                f"{files.checkpoints}"
            )


def _load_protagonist(config: TrainConfig, algorithm: Algorithm) -> jax.Array:
    """The flat actor vector of the checkpoint named by ``config.protagonist`` (RUN_DIR@STEP)."""
    from m2td3.algorithms.learner import Parts

    run_dir, _, step = config.protagonist.rpartition("@")
    parts = Parts(algorithm.spec, config.hyperparameters, config.steps, use_omega=False)
    template = parts.actor_flat.unravel(jnp.zeros(parts.actor_flat.size))
    params = load_pytree(RunFiles(Path(run_dir)).policy(int(step)), template, "policy checkpoint")
    return parts.actor_flat.ravel(params)


def _open_run(files: RunFiles, config: TrainConfig, resume: bool) -> None:
    """Check a resume against the saved config, or create the folder of a new run."""
    if resume:
        saved = TrainConfig.from_json(read_json(files.config, "run config"))
        differing = saved.differences(config)
        if differing:
            raise M2TD3Error(
                f"refusing to resume {files.root}: the config differs in {', '.join(differing)}"
            )
    else:
        if files.config.exists():
            raise M2TD3Error(f"{files.root} already holds a run; use --resume or another folder")
        files.root.mkdir(parents=True, exist_ok=True)
        write_json(files.config, config.to_json())


def train(
    config: TrainConfig,
    run_dir: Path | None = None,
    *,
    resume: bool = False,
    progress: bool = False,
    stop_after: int | None = None,
) -> TrainResult:
    """Train (or resume) one run; returns the final learner state.

    ``stop_after`` ends the loop early at that step without finishing the run (used to
    simulate interruptions); the run stays resumable.
    """
    files = RunFiles(run_dir or default_run_dir(config))
    _open_run(files, config, resume)
    if config.algorithm in ON_POLICY:
        from m2td3.training.onpolicy import train_rarl_trpo

        env = gym.make(get_scenario(config.scenario).gym_id)
        return train_rarl_trpo(
            config,
            files,
            env,
            env_spec(env),
            resume=resume,
            progress=progress,
            stop_after=stop_after,
        )
    env, algorithm = build(config)
    run = SeedRun(config, files, algorithm, env, resume, stop_after, progress)
    state = _drive([run], algorithm)
    return run.result(state)


def train_seeds(
    config: TrainConfig, seeds: list[int], run_dirs: list[Path], *, progress: bool = False
) -> list[TrainResult]:
    """Train K independent seeds in one process: their K environments step together and
    their learner updates run as one ``vmap``-ped call (on a GPU, K seeds cost little more than
    one). Each seed's run folder is the one it would get if trained alone; resume a seed with
    ``train(..., resume=True)`` on its folder."""
    if len(seeds) != len(run_dirs) or len(set(seeds)) != len(seeds):
        raise M2TD3Error("give one run folder per seed, and distinct seeds")
    if config.algorithm in ON_POLICY:
        raise M2TD3Error(f"{config.algorithm} is on-policy; train its seeds one at a time")
    runs, algorithm = [], None
    for seed, run_dir in zip(seeds, run_dirs):
        seed_config = dataclasses.replace(config, seed=int(seed))
        files = RunFiles(run_dir)
        _open_run(files, seed_config, resume=False)
        env, algorithm = build(seed_config)
        runs.append(SeedRun(seed_config, files, algorithm, env, False, None, progress=False))
    states = _drive(runs, algorithm, batched=True)
    return [run.result(jax.tree.map(lambda x, k=k: x[k], states)) for k, run in enumerate(runs)]


class SeedRun:
    """One seed's share of the loop: its environment, replay buffer, host RNG, progress,
    checkpoints and logs. The driver (:func:`_drive`) owns the learner state and the calls."""

    def __init__(
        self,
        config: TrainConfig,
        files: RunFiles,
        algorithm: Algorithm,
        env: gym.Env,
        resume: bool,
        stop_after: int | None,
        progress: bool,
    ):
        self.config, self.files, self.algorithm, self.env = config, files, algorithm, env
        self.hp = hp = config.hyperparameters
        self.buffer = ReplayBuffer(min(hp.buffer_size, config.steps), algorithm.spec)
        state = algorithm.init(jax.random.PRNGKey(config.seed))
        if config.protagonist:  # td3-attack: the attacked policy, frozen
            state = state.replace(
                nets=state.nets.replace(actor=_load_protagonist(config, algorithm))
            )
        self.rng = np.random.Generator(np.random.PCG64(np.random.SeedSequence([config.seed, 1])))
        self.loop = LoopState()
        if resume and files.latest_state.exists():  # else: killed before the first state save
            state, self.loop = _load_state(files, algorithm, self.buffer, state)
            self.rng.bit_generator.state = self.loop.rng_state
        self.initial_state = state
        self.logger = RunLogger(files.root, resume_step=self.loop.step if resume else None)
        self.end = config.steps if stop_after is None else min(stop_after, config.steps)
        self.bar = _Progress(config, self.loop.step) if progress else None
        self.low, self.high = env.action_space.low, env.action_space.high
        self.returns: list[float] = []
        self.metrics: Any = None  # this seed's metrics of the last update (device arrays)
        self.next_state_save = (self.loop.step // config.state_interval + 1) * config.state_interval
        self.started = self.session_start = time.perf_counter()
        self.started_step = self.loop.step
        self.window_time, self.window_step = self.started, self.loop.step
        self.in_episode = self.done = False
        self.obs: np.ndarray | None = None
        self.omega: np.ndarray | None = None
        self.episode_return, self.episode_length = 0.0, 0

    def start_episode(self, state: LearnerState) -> LearnerState:
        """Alg. 2 lines 8-9 and 16-17: ω ~ α_t, s ~ p⁰_ω."""
        first_step = self.loop.step + 1
        if self.learns_at(first_step):  # official code (D1): no refresh during the warm-up
            state = self.algorithm.begin_episode(state)
        omega = self.algorithm.episode_omega(state, self.rng, first_step)
        options = None if omega is None else {"omega": omega}
        seed = episode_seed(self.config.seed, self.loop.episode)
        self.obs, _ = self.env.reset(seed=seed, options=options)
        self.omega = self.env.unwrapped.omega
        self.episode_return, self.episode_length = 0.0, 0
        self.in_episode, self.done = True, False
        return state

    def step(self, t: int, mean: np.ndarray | None, state: Any) -> None:
        """Act (eq. 10), interact, store (Alg. 2 lines 12-14). ``state()`` gives this seed's
        learner state, only needed when the adversary picks ω every step."""
        hp = self.hp
        stored_action = None
        if t <= hp.start_steps:  # uniform actions during warm-up
            action = self.rng.uniform(self.low, self.high)
        else:
            noise = self.rng.normal(
                0.0, hp.action_noise * self.algorithm.spec.max_action, size=mean.shape
            )
            action = np.clip(mean + noise, self.low, self.high)
            if not hp.store_clipped_action:  # official code (D7): store μ(s) + noise as drawn
                stored_action = mean + noise
        if self.algorithm.step_omega is not None:  # RARL: the adversary picks this step's ω
            self.omega = self.algorithm.step_omega(state(), self.obs, self.rng, t)
            self.env.unwrapped.set_omega(self.omega)
        next_obs, reward, terminated, truncated, _ = self.env.step(action.astype(np.float32))
        stored_terminal = terminated or (truncated and hp.timeout_is_terminal)
        stored_action = action if stored_action is None else stored_action
        self.buffer.add(
            self.obs, stored_action, reward, next_obs, float(stored_terminal), self.omega
        )
        self.obs = next_obs
        self.episode_return += float(reward)
        self.episode_length += 1
        self.loop.step = t
        self.done = terminated or truncated

    def learns_at(self, t: int) -> bool:
        """Whether step t learns: always (paper), or only after T_rand (official code, D1)."""
        return self.hp.learn_during_warmup or t > self.hp.start_steps

    def sample(self, t: int) -> np.ndarray | None:
        if not self.learns_at(t):
            return None
        if self.buffer.size < self.hp.batch_size:  # Alg. 2: learning starts with a mini-batch
            return None
        return self.buffer.sample(self.rng, self.hp.batch_size)

    def after_step(self, t: int, state: Any) -> None:
        """Checkpoints and logs of step t; then the episode's end and the full state."""
        config = self.config
        if t % config.checkpoint_interval == 0 or t == config.steps:
            current = state()
            save_pytree(self.files.policy(t), self.algorithm.actor_params(current))
            if self.algorithm.adversary_params is not None:
                save_pytree(self.files.adversary(t), self.algorithm.adversary_params(current))
        if t % config.log_interval == 0 and self.metrics is not None:
            now = time.perf_counter()
            values = self.metrics()
            _check_finite(values, t, self.files)
            values["steps_per_second"] = (t - self.window_step) / max(now - self.window_time, 1e-9)
            self.window_time, self.window_step = now, t
            self.logger.log("train", t, values)
            if self.bar:
                last = self.returns[-1] if self.returns else None
                self.bar.update(t, values["steps_per_second"], last)
        if self.done:
            self.loop.episode += 1
            self.loop.last_episode_length = self.episode_length
            self.returns.append(self.episode_return)
            self.logger.log(
                "episode",
                t,
                {"return": self.episode_return, "length": self.episode_length, "omega": self.omega},
            )
            self.in_episode = False
        finished = t >= config.steps
        if finished or (self.done and t >= self.next_state_save):
            if self.metrics is not None:
                _check_finite(self.metrics(), t, self.files)
            self.loop.rng_state = self.rng.bit_generator.state
            self.loop.wall_seconds += time.perf_counter() - self.started
            self.started = time.perf_counter()
            save_state(self.files, state(), self.loop, self.buffer)
            self.logger.flush()
            self.next_state_save = (t // config.state_interval + 1) * config.state_interval

    def close(self) -> None:
        self.logger.close()
        if self.bar:
            self.bar.close()
        self.env.close()

    def result(self, state: LearnerState) -> TrainResult:
        loop = self.loop
        rate = (loop.step - self.started_step) / max(time.perf_counter() - self.session_start, 1e-9)
        if loop.step >= self.config.steps:
            write_json(
                self.files.summary,
                {
                    "steps": loop.step,
                    "episodes": loop.episode,
                    "wall_seconds": loop.wall_seconds,
                    "last_episode_returns": self.returns[-10:],
                },
            )
        return TrainResult(
            self.files.root, state, self.algorithm, loop.step, loop.episode, rate, self.returns
        )


def _drive(runs: list[SeedRun], algorithm: Algorithm, batched: bool = False) -> Any:
    """The loop (Alg. 2) over one seed, or over K seeds in lockstep with batched calls."""
    if batched:
        states = jax.tree.map(lambda *xs: jnp.stack(xs), *[r.initial_state for r in runs])
        act = jax.jit(jax.vmap(algorithm.act))
        update = jax.jit(jax.vmap(algorithm.update, in_axes=(0, 0, None, 0)), donate_argnums=0)
    else:
        states, act, update = runs[0].initial_state, algorithm.act, algorithm.update
    box: dict[str, Any] = {"states": states}

    def seed_state(k: int) -> Callable[[], Any]:
        if not batched:
            return lambda: box["states"]
        return lambda: jax.tree.map(lambda x: x[k], box["states"])

    def seed_metrics(metrics: dict[str, Any], k: int) -> Callable[[], dict[str, Any]]:
        if not batched:
            return lambda: jax.device_get(metrics)
        return lambda: {name: value[k] for name, value in jax.device_get(metrics).items()}

    t, end = runs[0].loop.step, runs[0].end
    start_steps = algorithm.hp.start_steps
    try:
        while t < end:
            for k, run in enumerate(runs):
                if not run.in_episode:
                    state = run.start_episode(seed_state(k)())
                    if algorithm.begin_episode is not identity:  # e.g. the official refresh
                        box["states"] = _put(box["states"], k, state, batched)
            t += 1
            means = None
            if t > start_steps:
                obs = np.stack([run.obs for run in runs])
                if batched:
                    means = np.asarray(act(box["states"].nets.actor, obs[:, None]))[:, 0]
                else:
                    means = np.asarray(act(box["states"].nets.actor, obs))
            for k, run in enumerate(runs):
                run.step(t, None if means is None else means[k], seed_state(k))
            rows = [run.sample(t) for run in runs]
            if rows[0] is not None:  # Alg. 2 lines 21-27
                lengths = np.array([r.loop.last_episode_length for r in runs], np.int32)
                if batched:
                    box["states"], metrics = update(
                        box["states"], np.stack(rows), np.int32(t), lengths
                    )
                else:
                    box["states"], metrics = update(box["states"], rows[0], np.int32(t), lengths[0])
                for k, run in enumerate(runs):
                    run.metrics = seed_metrics(metrics, k)
            for k, run in enumerate(runs):
                run.after_step(t, seed_state(k))
    finally:
        for run in runs:
            run.close()
    return box["states"]


def _put(states: Any, k: int, state: Any, batched: bool) -> Any:
    if not batched:
        return state
    return jax.tree.map(lambda stacked, one: stacked.at[k].set(one), states, state)


class _Progress:
    """A rich progress bar with env-steps/s and the latest episode return."""

    def __init__(self, config: TrainConfig, completed: int):
        from rich.progress import (
            BarColumn,
            MofNCompleteColumn,
            Progress,
            TextColumn,
            TimeRemainingColumn,
        )

        self.progress = Progress(
            TextColumn(f"{config.algorithm} on {config.scenario} (seed {config.seed})"),
            BarColumn(),
            MofNCompleteColumn(),
            TextColumn("{task.fields[rate]}"),
            TextColumn("{task.fields[ret]}"),
            TimeRemainingColumn(),
        )
        self.task = self.progress.add_task(
            "train", total=config.steps, completed=completed, rate="", ret=""
        )
        self.progress.start()

    def update(self, step: int, rate: float, last_return: float | None) -> None:
        ret = "" if last_return is None else f"return {last_return:.1f}"
        self.progress.update(self.task, completed=step, rate=f"{rate:.0f} steps/s", ret=ret)

    def close(self) -> None:
        self.progress.stop()
