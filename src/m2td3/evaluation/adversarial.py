"""Worst case under adversarial forces (seed Appendix J): attack a trained protagonist.

For a protagonist μ, a fresh TD3 adversary ξ_m is trained against it (μ frozen) ``repeats``
times for ``steps`` steps each; every ``record_every`` steps the adversary is checkpointed and
the protagonist's return R(μ, ξ_{m,t}) is measured with both policies deterministic. The
estimate is ``R_worst(μ) = min_m min_t R(μ, ξ_{m,t})``; the reference is the return without any
force. Results go to ``RUN_DIR/adversarial/``; every attack is a resumable run of its own, and
measured records are kept, so an interrupted estimate continues where it stopped.
"""

from __future__ import annotations

import shutil
import sys
from pathlib import Path
from typing import Any

import numpy as np

from m2td3.algorithms.rarl import action_to_omega
from m2td3.errors import M2TD3Error
from m2td3.evaluation.engine import rollout_seed
from m2td3.run_folder import (
    Policy,
    RunFolder,
    TrainConfig,
    exclusive,
    load_adversary,
    load_policy,
    read_config,
    write_json,
)
from m2td3.run_folder.files import read_json
from m2td3.scenarios import ForceScenario, get_scenario
from m2td3.scenarios.spec import env_spec, scenario_spec
from m2td3.scenarios.vector import OmegaVectorEnv
from m2td3.training.loop import train  # the attacks are training runs of their own


def returns_under_adversary(
    protagonist: Policy, adversary: Policy | None, scenario: str, episodes: int = 10, seed: int = 0
) -> np.ndarray:
    """Deterministic episodes in lockstep on one vector env; ``adversary(obs) -> a ∈ [-1, 1]^k``
    picks each step's force (None: no force). Returns the undiscounted return of each episode."""
    envs = OmegaVectorEnv(episodes, get_scenario(scenario))
    try:
        seeds = [rollout_seed(seed, 3_000_000, e) for e in range(episodes)]
        obs, _ = envs.reset(seed=seeds)
        spec = env_spec(envs)
        totals, active = np.zeros(episodes), np.ones(episodes, bool)
        while active.any():
            actions = np.asarray(protagonist(obs))
            if adversary is not None:
                forces = action_to_omega(spec, np.asarray(adversary(obs)))
                envs.set_omega(forces, active)
            obs, rewards, terminated, truncated, _ = envs.step(actions)
            totals += np.where(active, rewards, 0.0)
            active &= ~(terminated | truncated)
        return totals
    finally:
        envs.close()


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
    run = RunFolder(run_dir)
    config = read_config(run)
    scenario = get_scenario(config.scenario)
    if not isinstance(scenario, ForceScenario):
        raise M2TD3Error(
            f"{config.scenario} is not an adversarial-force scenario; use the grid "
            "evaluation (m2td3 evaluate without --adversary)"
        )
    (step,) = run.resolve_checkpoints("last" if checkpoint == "last" else int(checkpoint))
    if repeats < 1 or steps < 1 or record_every < 1 or episodes < 1:
        raise M2TD3Error("repeats, steps, record_every and episodes must all be >= 1")
    with exclusive(run.lock_file, "run folder"):
        return _estimate(
            run,
            config,
            scenario,
            step,
            repeats,
            steps,
            record_every,
            episodes,
            seed,
            overrides,
            progress,
        )


def _estimate(
    run: RunFolder,
    config: TrainConfig,
    scenario: ForceScenario,
    step: int,
    repeats: int,
    steps: int,
    record_every: int,
    episodes: int,
    seed: int,
    overrides: dict[str, Any] | None,
    progress: bool,
) -> dict[str, Any]:
    protagonist = load_policy(run, step)
    hidden = tuple(config.hyperparameters.hidden)
    obs_dim = scenario_spec(scenario).obs_dim
    reference = float(
        returns_under_adversary(protagonist, None, scenario.name, episodes, seed).mean()
    )
    attacks = []
    for m in range(repeats):
        attack_run = run.attack(m)
        attack = TrainConfig.create(
            scenario.name,
            "td3-attack",
            seed=seed * 1000 + m,
            steps=steps,
            checkpoint_interval=record_every,
            overrides={"hidden": hidden, **(overrides or {})},
            protagonist=f"{run.root.resolve()}@{step}",
        )
        if attack_run.is_run() and read_config(attack_run).differences(attack):
            # The attack was trained against another protagonist or budget: never reuse it.
            print(f"retraining attack {m}: its config differs from this request", file=sys.stderr)
            shutil.rmtree(attack_run.root)
        if not attack_run.finished():
            train(attack, attack_run.root, resume=attack_run.is_run(), progress=progress)
        records = _records(run, m, protagonist.sha256)
        for t in attack_run.adversary_steps():
            adversary = load_adversary(attack_run, t, hidden, obs_dim, scenario.dim)
            key = f"{t}"
            if key in records and records[key].get("adversary_sha256") == adversary.sha256:
                continue
            value = returns_under_adversary(protagonist, adversary, scenario.name, episodes, seed)
            records[key] = {
                "return": float(value.mean()),
                "adversary_sha256": adversary.sha256,
            }
            write_json(
                run.attack_records(m),
                {"protagonist_sha256": protagonist.sha256, "records": records},
            )
        attacks.append(
            {
                "attack": m,
                "records": [
                    {"step": int(t), "return": r["return"]}
                    for t, r in sorted(records.items(), key=lambda item: int(item[0]))
                ],
            }
        )
    worst = worst_of([[r["return"] for r in a["records"]] for a in attacks])
    summary = {
        "scenario": scenario.name,
        "algorithm": config.algorithm,
        "seed": config.seed,
        "checkpoint": step,
        "policy_sha256": protagonist.sha256,
        "reference": reference,
        "worst": worst,
        "repeats": repeats,
        "attack_steps": steps,
        "record_every": record_every,
        "episodes": episodes,
        "attacks": attacks,
    }
    write_json(run.adversarial_summary, summary)
    return summary


def _records(run: RunFolder, attack: int, protagonist_sha256: str) -> dict[str, dict]:
    """An attack's measured returns, kept only if measured against this very protagonist."""
    path = run.attack_records(attack)
    if not path.exists():
        return {}
    try:
        data = read_json(path, "attack records")
    except M2TD3Error:
        return {}
    if not isinstance(data, dict) or data.get("protagonist_sha256") != protagonist_sha256:
        return {}
    records = data.get("records")
    return records if isinstance(records, dict) else {}


def worst_of(records: list[list[float]]) -> float:
    """R_worst = min over attacks m and record times t of R(μ, ξ_{m,t})."""
    values = [v for attack in records for v in attack]
    if not values:
        raise M2TD3Error("no recorded return to take the minimum of")
    return float(min(values))
