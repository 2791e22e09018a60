"""The on-policy loop of RARL (TRPO): alternating TRPO iterations of protagonist and adversary.

Each iteration collects whole episodes (at least ``trpo_batch_steps`` steps) with both stochastic
policies acting, the adversary choosing ω at every step, then one TRPO step of the agent whose
turn it is (protagonist on even iterations on reward r, adversary on odd ones on -r; RARL's
N_μ = N_ν = 1). Checkpoints, logs and the resumable state follow the off-policy run folder; the
state is written at iteration ends, which are episode ends, so a resumed run is exact.

Checkpoints fall at iteration ends, not at multiples of the checkpoint interval: a checkpoint
that crosses a multiple of ``evaluate_every`` is evaluated in the background (and the last one),
and the callbacks see every checkpoint and log record as the off-policy loop's do. A callback's
``"stop"`` ends the run at that iteration end, with a state saved there.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from m2td3.algorithms.rarl import action_to_omega
from m2td3.algorithms.trpo import TRPO, Rollout, TRPOConfig
from m2td3.errors import M2TD3Error
from m2td3.run_folder import RunFolder, RunLogger, TrainConfig, load_state, save_state
from m2td3.run_folder.tracking import SafeTracker
from m2td3.scenarios import MAX_EPISODE_STEPS
from m2td3.scenarios.spec import env_spec
from m2td3.scenarios.vector import OmegaVectorEnv
from m2td3.training.background import BackgroundEvaluator, EvaluateEvery
from m2td3.training.common import (
    TrainResult,
    episode_seed,
    last_finite_checkpoint,
    save_checkpoint,
    write_summary,
)
from m2td3.training.interrupt import StepBoundary
from m2td3.training.progress import Progress
from m2td3.training.session import report_checkpoints


@dataclass
class OnPolicyLoop:
    step: int = 0
    episode: int = 0
    iteration: int = 0
    rng_state: dict[str, Any] | None = None


def train_rarl_trpo(
    config: TrainConfig,
    files: RunFolder,
    *,
    resume: bool,
    progress: bool,
    stop_after: int | None,
    callbacks: Sequence[Callable[[dict[str, Any]], str | None]] = (),
    evaluate_every: EvaluateEvery | None = None,
    tracker: SafeTracker | None = None,
) -> TrainResult:
    env = OmegaVectorEnv(1, config.scenario)  # one sub-env: episodes are collected one by one
    spec = env_spec(env)
    hp = config.hyperparameters
    trpo_config = TRPOConfig.from_hyperparameters(hp)
    protagonist = TRPO(
        spec.obs_dim, spec.action_dim, spec.max_action, tuple(hp.hidden), hp.gamma, trpo_config
    )
    adversary = TRPO(spec.obs_dim, spec.omega_dim, 1.0, tuple(hp.hidden), hp.gamma, trpo_config)
    k_p, k_a = jax.random.split(jax.random.PRNGKey(config.seed))
    state = {"protagonist": protagonist.init(k_p), "adversary": adversary.init(k_a)}
    rng = np.random.Generator(np.random.PCG64(np.random.SeedSequence([config.seed, 1])))
    loop = OnPolicyLoop()
    saved = load_state(files, state, OnPolicyLoop) if resume else None
    if saved is not None:
        state, loop = saved
        rng.bit_generator.state = loop.rng_state

    means = jax.jit(lambda p, a, obs: (protagonist.mean(p, obs), adversary.mean(a, obs)))
    updates = {"protagonist": jax.jit(protagonist.update), "adversary": jax.jit(adversary.update)}
    logger = RunLogger(files, resume_step=loop.step if resume else None, tracker=tracker)
    bar = Progress(config, loop.step) if progress else None
    end = config.steps if stop_after is None else min(stop_after, config.steps)
    max_action = spec.max_action
    returns: list[float] = []
    next_checkpoint = (loop.step // config.checkpoint_interval + 1) * config.checkpoint_interval
    next_save = (loop.step // config.state_interval + 1) * config.state_interval
    started, first_step = time.perf_counter(), loop.step
    window_time, window_step = started, loop.step
    evaluator = None
    if evaluate_every is not None:
        evaluator = BackgroundEvaluator(files, evaluate_every, config.steps)
    evaluated_up_to = loop.step // evaluate_every.every if evaluate_every is not None else 0
    if evaluator is not None and resume:  # checkpoints whose evaluation was interrupted
        crossed, previous = [], 0
        for step in (s for s in files.policy_steps() if s <= loop.step):  # later: rewritten
            every = evaluator.settings.every
            if step // every > previous // every or step == config.steps:
                crossed.append(step)
            previous = step
        evaluator.catch_up(crossed)
    try:
        with StepBoundary() as ctrl_c:  # Ctrl-C stops between two steps, never inside one
            while loop.step < end:
                learner = "protagonist" if loop.iteration % 2 == 0 else "adversary"
                p_std = np.exp(np.asarray(protagonist.split(state["protagonist"].policy)[1]))
                a_std = np.exp(np.asarray(adversary.split(state["adversary"].policy)[1]))
                columns: dict[str, list] = {
                    k: []
                    for k in ("obs", "a_p", "a_adv", "reward", "next_obs", "terminated", "done")
                }
                collected = 0
                while collected < hp.trpo_batch_steps and loop.step < end:
                    first, _ = env.reset(
                        seed=[episode_seed(config.seed, loop.episode, hp.reset_seed)]
                    )
                    obs = first[0]
                    episode_return, episode_length, done = 0.0, 0, False
                    while not done and loop.step < end:
                        ctrl_c.check()
                        mean_p, mean_a = means(
                            state["protagonist"].policy,
                            state["adversary"].policy,
                            obs[None].astype(np.float32),
                        )
                        a_p = np.asarray(mean_p)[0] + p_std * rng.normal(size=p_std.shape)
                        a_adv = np.asarray(mean_a)[0] + a_std * rng.normal(size=a_std.shape)
                        env.set_omega(action_to_omega(spec, a_adv)[None])
                        sent = np.clip(a_p, -max_action, max_action).astype(np.float32)
                        batch = env.step(sent[None])
                        next_obs, reward, terminated, truncated = (
                            column[0] for column in batch[:4]
                        )
                        done = bool(terminated or truncated)
                        for name, value in (
                            ("obs", obs),
                            ("a_p", a_p),
                            ("a_adv", a_adv),
                            ("reward", reward),
                            ("next_obs", next_obs),
                            ("terminated", float(terminated)),
                            ("done", float(done)),
                        ):
                            columns[name].append(value)
                        obs = next_obs
                        episode_return += float(reward)
                        episode_length += 1
                        loop.step += 1
                        collected += 1
                    if done:
                        loop.episode += 1
                        returns.append(episode_return)
                        logger.log(
                            "episode",
                            loop.step,
                            {"return": episode_return, "length": episode_length},
                        )
                if not done:
                    if loop.step < config.steps:
                        break  # interrupted (stop_after) mid-episode: resume redoes this batch
                    columns["done"][-1] = 1.0  # the run's budget ends mid-episode: bootstrap there
                # Pad to one fixed length (a batch overruns by at most one episode) so the update
                # compiles once; padded steps carry mask 0 and done 1.
                size = hp.trpo_batch_steps + MAX_EPISODE_STEPS
                arrays = {
                    k: _pad(np.array(v, np.float32), size, 1.0 if k == "done" else 0.0)
                    for k, v in columns.items()
                }
                sign = 1.0 if learner == "protagonist" else -1.0
                rollout = Rollout(
                    obs=arrays["obs"],
                    reward=sign * arrays["reward"],
                    next_obs=arrays["next_obs"],
                    terminated=arrays["terminated"],
                    done=arrays["done"],
                    mask=_pad(np.ones(len(columns["obs"]), np.float32), size, 0.0),
                    action=arrays["a_p"] if learner == "protagonist" else arrays["a_adv"],
                )
                state[learner], info = updates[learner](state[learner], rollout)
                info = jax.device_get(info)
                if not all(np.isfinite(float(info[k])) for k in ("kl", "value_loss")):
                    raise M2TD3Error(
                        f"non-finite TRPO statistics at step {loop.step}; stopped "
                        f"({last_finite_checkpoint(files)})"
                    )
                loop.iteration += 1
                now = time.perf_counter()
                rate = (loop.step - window_step) / max(now - window_time, 1e-9)  # this iteration
                window_time, window_step = now, loop.step
                logged = {
                    **{k: float(v) for k, v in info.items()},
                    "adversary_phase": int(learner == "adversary"),
                    "steps_per_second": rate,
                }
                logger.log("train", loop.step, logged)
                if bar:
                    bar.update(loop.step, rate, returns[-1] if returns else None)
                finished = loop.step >= config.steps
                if loop.step >= next_checkpoint or finished:
                    for what, path, learner_, agent in (
                        ("policy", files.policy(loop.step), protagonist, "protagonist"),
                        ("adversary", files.adversary(loop.step), adversary, "adversary"),
                    ):
                        params = learner_.actor_params(state[agent].policy)
                        save_checkpoint(files, path, params, loop.step, what)
                    report_checkpoints(
                        tracker, files, [files.policy(loop.step), files.adversary(loop.step)]
                    )
                    next_checkpoint = (loop.step // config.checkpoint_interval + 1) * (
                        config.checkpoint_interval
                    )
                    checkpointed = True
                    if evaluator is not None:
                        crossed_every = loop.step // evaluator.settings.every > evaluated_up_to
                        evaluator.checkpoint_written(loop.step, crossed_every or finished)
                        evaluated_up_to = loop.step // evaluator.settings.every
                else:
                    checkpointed = False
                if evaluator is not None:
                    evaluator.poll()  # the evaluation writes its own eval records
                stop = bool(callbacks) and _call_back(
                    callbacks, config, files, loop.step, checkpointed, logged, returns
                )
                if loop.step >= next_save or finished or stop:
                    loop.rng_state = dict(rng.bit_generator.state)  # typed Mapping; a dict
                    save_state(files, state, loop, flush_logs=logger.flush)
                    next_save = (loop.step // config.state_interval + 1) * config.state_interval
                if stop:
                    break
        ended = time.perf_counter()  # the rate leaves out the wait for the evaluation queue
        if evaluator is not None:  # the queue is finished before train returns
            evaluator.poll(wait=True)
    except BaseException:
        if evaluator is not None:
            evaluator.stop()
        raise
    finally:
        logger.close()
        if tracker is not None:
            tracker.close(finished=loop.step >= config.steps)
        if bar:
            bar.close()
        env.close()
    if loop.step >= config.steps and not files.finished():
        write_summary(files, steps=loop.step, episodes=loop.episode, iterations=loop.iteration)
    rate = (loop.step - first_step) / max(ended - started, 1e-9)
    return TrainResult(files.root, state, None, loop.step, loop.episode, rate, returns)


def _call_back(
    callbacks: Sequence[Callable[[dict[str, Any]], str | None]],
    config: TrainConfig,
    files: RunFolder,
    step: int,
    checkpointed: bool,
    logged: dict[str, Any],
    returns: list[float],
) -> bool:
    """The callbacks at an iteration end's checkpoint and log record (after their files), as
    the off-policy loop calls them; True when one answered ``"stop"``."""
    answers = []
    for event in ("checkpoint", "log") if checkpointed else ("log",):
        info = {
            "event": event,
            "step": step,
            "total_steps": config.steps,
            "run_dir": files.root,
            "metrics": logged if event == "log" else {},
            "episode_returns": tuple(returns),
            "checkpoint": step if event == "checkpoint" else None,
        }
        answers += [callback(info) for callback in callbacks]
    return "stop" in answers


def _pad(array: np.ndarray, size: int, fill: float) -> jnp.ndarray:
    padded = np.full((size, *array.shape[1:]), fill, np.float32)
    padded[: len(array)] = array
    return jnp.asarray(padded)
