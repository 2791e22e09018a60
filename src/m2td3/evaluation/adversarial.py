"""Worst case under adversarial forces (seed Appendix J): attack a trained protagonist.

For a protagonist μ, a fresh TD3 adversary ξ_m is trained against it (μ frozen) ``repeats``
times for ``steps`` steps each; every ``record_every`` steps the adversary is checkpointed and
the protagonist's return R(μ, ξ_{m,t}) is measured with both policies deterministic. The
estimate is ``R_worst(μ) = min_m min_t R(μ, ξ_{m,t})``; the reference is the return without any
force. Results go to ``RUN_DIR/adversarial/``; every attack is a resumable run of its own, and
measured records are kept, so an interrupted estimate continues where it stopped.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

import gymnasium as gym
import jax
import jax.numpy as jnp
import numpy as np

from m2td3.algorithms.networks import Actor
from m2td3.algorithms.rarl import action_to_omega
from m2td3.errors import M2TD3Error
from m2td3.evaluation.engine import rollout_seed
from m2td3.scenarios import ForceScenario, get_scenario
from m2td3.training.config import TrainConfig
from m2td3.training.loop import RunFiles, env_spec, train
from m2td3.training.policy import load_policy, policy_checkpoints
from m2td3.training.storage import load_pytree, read_json, write_json

Policy = Callable[[np.ndarray], np.ndarray]


def returns_under_adversary(
    protagonist: Policy, adversary: Policy | None, scenario: str, episodes: int = 10, seed: int = 0
) -> np.ndarray:
    """Deterministic episodes in lockstep; ``adversary(obs) -> a ∈ [-1, 1]^k`` picks each
    step's force (None: no force). Returns the undiscounted return of each episode."""
    gym_id = get_scenario(scenario).gym_id
    envs = [gym.make(gym_id) for _ in range(episodes)]
    obs = np.stack(
        [env.reset(seed=rollout_seed(seed, 3_000_000, e))[0] for e, env in enumerate(envs)]
    )
    spec = env_spec(envs[0])
    totals, active = np.zeros(episodes), np.ones(episodes, bool)
    while active.any():
        actions = np.asarray(protagonist(obs))
        forces = None if adversary is None else action_to_omega(spec, np.asarray(adversary(obs)))
        for i in np.flatnonzero(active):
            if forces is not None:
                envs[i].unwrapped.set_force(forces[i])
            obs[i], reward, terminated, truncated, _ = envs[i].step(actions[i])
            totals[i] += reward
            active[i] = not (terminated or truncated)
    for env in envs:
        env.close()
    return totals


def load_adversary(
    attack_dir: Path, step: int, hidden: tuple[int, ...], obs_dim: int, force_dim: int
) -> Policy:
    actor = Actor(force_dim, 1.0, hidden)
    template = actor.init(jax.random.PRNGKey(0), jnp.zeros((1, obs_dim)))
    params = load_pytree(RunFiles(attack_dir).adversary(step), template, "adversary checkpoint")
    forward = jax.jit(actor.apply)
    return lambda obs: np.asarray(forward(params, np.asarray(obs, np.float32)))


def estimate_adversarial_worst_case(
    run_dir: Path,
    checkpoint: int | str = "last",
    repeats: int = 3,
    steps: int = 2_000_000,
    record_every: int = 100_000,
    episodes: int = 10,
    seed: int = 0,
    overrides: dict[str, Any] | None = None,
    progress: bool = False,
) -> dict[str, Any]:
    run_dir = Path(run_dir)
    config = TrainConfig.from_json(read_json(RunFiles(run_dir).config, "run config"))
    scenario = get_scenario(config.scenario)
    if not isinstance(scenario, ForceScenario):
        raise M2TD3Error(
            f"{config.scenario} is not an adversarial-force scenario; use the grid "
            "evaluation (m2td3 evaluate without --adversary)"
        )
    available = policy_checkpoints(run_dir)
    if not available:
        raise M2TD3Error(f"run {run_dir} has no policy checkpoint")
    step = available[-1] if checkpoint == "last" else int(checkpoint)
    if step not in available:
        raise M2TD3Error(f"run {run_dir} has no checkpoint at step {step}; available: {available}")
    if repeats < 1 or steps < 1 or record_every < 1 or episodes < 1:
        raise M2TD3Error("repeats, steps, record_every and episodes must all be >= 1")
    protagonist = load_policy(run_dir, step)
    root = run_dir / "adversarial"
    hidden = tuple(config.hyperparameters.hidden)
    obs_dim = gym.make(scenario.gym_id).observation_space.shape[0]
    reference = float(
        returns_under_adversary(protagonist, None, scenario.name, episodes, seed).mean()
    )
    attacks = []
    for m in range(repeats):
        attack_dir = root / f"attack_{m}"
        attack = TrainConfig.create(
            scenario.name,
            "td3-attack",
            seed=seed * 1000 + m,
            steps=steps,
            checkpoint_interval=record_every,
            overrides={"hidden": hidden, **(overrides or {})},
            protagonist=f"{run_dir.resolve()}@{step}",
        )
        finished = (attack_dir / "summary.json").exists()
        if not finished:
            train(
                attack, attack_dir, resume=(attack_dir / "config.json").exists(), progress=progress
            )
        records_path = attack_dir / "records.json"
        records = {
            int(k): v for k, v in (read_json(records_path) if records_path.exists() else {}).items()
        }
        for t in sorted(
            int(p.stem.split("_")[1])
            for p in (attack_dir / "checkpoints").glob("adversary_*.msgpack")
        ):
            if t not in records:
                adversary = load_adversary(attack_dir, t, hidden, obs_dim, scenario.dim)
                records[t] = float(
                    returns_under_adversary(
                        protagonist, adversary, scenario.name, episodes, seed
                    ).mean()
                )
                write_json(records_path, {str(k): v for k, v in sorted(records.items())})
        attacks.append(
            {"attack": m, "records": [{"step": t, "return": r} for t, r in sorted(records.items())]}
        )
    worst = worst_of([[r["return"] for r in a["records"]] for a in attacks])
    summary = {
        "scenario": scenario.name,
        "algorithm": config.algorithm,
        "seed": config.seed,
        "checkpoint": step,
        "reference": reference,
        "worst": worst,
        "repeats": repeats,
        "attack_steps": steps,
        "record_every": record_every,
        "episodes": episodes,
        "attacks": attacks,
    }
    write_json(root / "summary.json", summary)
    return summary


def worst_of(records: list[list[float]]) -> float:
    """R_worst = min over attacks m and record times t of R(μ, ξ_{m,t})."""
    values = [v for attack in records for v in attack]
    if not values:
        raise M2TD3Error("no recorded return to take the minimum of")
    return float(min(values))
