"""The one off-policy training loop (seed Alg. 2) shared by every algorithm.

The loop owns the environment, the replay buffer, the host RNG, checkpoints and logs; the
algorithm is only its pure functions (``act``, ``update``, ``begin_episode``, ``episode_omega``).
"""

from __future__ import annotations

import dataclasses
import math
import shutil
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import gymnasium as gym
import jax
import jax.numpy as jnp
import numpy as np

from m2td3.algorithms import ON_POLICY, Algorithm, EnvSpec, LearnerState, make_algorithm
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
    hp = config.hyperparameters
    spec = algorithm.spec
    buffer = ReplayBuffer(min(hp.buffer_size, config.steps), spec)
    state = algorithm.init(jax.random.PRNGKey(config.seed))
    if config.protagonist:  # td3-attack: the attacked policy, frozen
        state = state.replace(nets=state.nets.replace(actor=_load_protagonist(config, algorithm)))
    rng = np.random.Generator(np.random.PCG64(np.random.SeedSequence([config.seed, 1])))
    loop = LoopState()
    if resume and files.latest_state.exists():  # else: killed before the first state save
        state, loop = _load_state(files, algorithm, buffer, state)
        rng.bit_generator.state = loop.rng_state

    logger = RunLogger(files.root, resume_step=loop.step if resume else None)
    end = config.steps if stop_after is None else min(stop_after, config.steps)
    bar = _Progress(config, loop.step) if progress else None
    max_action = spec.max_action
    low, high = env.action_space.low, env.action_space.high
    metrics: dict[str, Any] = {}
    returns: list[float] = []
    next_state_save = (loop.step // config.state_interval + 1) * config.state_interval
    started, started_step = time.perf_counter(), loop.step
    session_start = started
    window_time, window_step = started, loop.step

    try:
        while loop.step < end:
            # Episode start (Alg. 2 lines 8-9 and 16-17): ω ~ α_t, s ~ p⁰_ω.
            state = algorithm.begin_episode(state)
            omega = algorithm.episode_omega(state, rng, loop.step + 1)
            options = None if omega is None else {"omega": omega}
            obs, _ = env.reset(seed=episode_seed(config.seed, loop.episode), options=options)
            omega = env.unwrapped.omega
            episode_return, episode_length, done = 0.0, 0, False
            while not done and loop.step < end:
                loop.step += 1
                t = loop.step
                if t <= hp.start_steps:  # eq. (10): uniform actions during warm-up
                    action = rng.uniform(low, high)
                else:
                    mean = np.asarray(algorithm.act(state.nets.actor, obs[None]))[0]
                    noise = rng.normal(0.0, hp.action_noise * max_action, size=mean.shape)
                    action = np.clip(mean + noise, low, high)
                if algorithm.step_omega is not None:  # RARL: the adversary picks this step's ω
                    omega = algorithm.step_omega(state, obs, rng, t)
                    env.unwrapped.set_omega(omega)
                next_obs, reward, terminated, truncated, _ = env.step(action.astype(np.float32))
                stored_terminal = terminated or (truncated and hp.timeout_is_terminal)
                buffer.add(obs, action, reward, next_obs, float(stored_terminal), omega)
                obs = next_obs
                episode_return += float(reward)
                episode_length += 1
                done = terminated or truncated

                if buffer.size >= hp.batch_size:  # Alg. 2 lines 21-27
                    state, metrics = algorithm.update(
                        state,
                        buffer.sample(rng, hp.batch_size),
                        np.int32(t),
                        np.int32(loop.last_episode_length),
                    )
                if t % config.checkpoint_interval == 0 or t == config.steps:
                    save_pytree(files.policy(t), algorithm.actor_params(state))
                    if algorithm.adversary_params is not None:
                        save_pytree(files.adversary(t), algorithm.adversary_params(state))
                if t % config.log_interval == 0 and metrics:
                    now = time.perf_counter()
                    values = jax.device_get(metrics)
                    _check_finite(values, t, files)
                    values["steps_per_second"] = (t - window_step) / max(now - window_time, 1e-9)
                    window_time, window_step = now, t
                    logger.log("train", t, values)
                    if bar:
                        bar.update(t, values["steps_per_second"], returns[-1] if returns else None)

            if done:
                loop.episode += 1
                loop.last_episode_length = episode_length
                returns.append(episode_return)
                logger.log(
                    "episode",
                    loop.step,
                    {
                        "return": episode_return,
                        "length": episode_length,
                        "omega": omega,
                    },
                )
            finished = loop.step >= config.steps
            if finished or (done and loop.step >= next_state_save):
                if metrics:
                    _check_finite(jax.device_get(metrics), loop.step, files)
                loop.rng_state = rng.bit_generator.state
                loop.wall_seconds += time.perf_counter() - started
                started = time.perf_counter()
                save_state(files, state, loop, buffer)
                logger.flush()
                next_state_save = (loop.step // config.state_interval + 1) * config.state_interval
    finally:
        logger.close()
        if bar:
            bar.close()
        env.close()

    rate = (loop.step - started_step) / max(time.perf_counter() - session_start, 1e-9)
    if loop.step >= config.steps:
        write_json(
            files.summary,
            {
                "steps": loop.step,
                "episodes": loop.episode,
                "wall_seconds": loop.wall_seconds,
                "last_episode_returns": returns[-10:],
            },
        )
    return TrainResult(files.root, state, algorithm, loop.step, loop.episode, rate, returns)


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
