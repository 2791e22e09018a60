"""The force setting's worst case (seed Appendix J), as ``m2td3 evaluate --adversary`` and the
API run it: attack a trained protagonist.

For a protagonist μ, a fresh TD3 adversary ξ_m is trained against it (μ frozen) ``repeats``
times for ``steps`` steps each; every ``record_every`` steps the adversary is checkpointed and
the protagonist's return R(μ, ξ_{m,t}) is measured with both policies deterministic. The
estimate is ``R_worst(μ) = min_m min_t R(μ, ξ_{m,t})``; the reference is the return without any
force. Results go to ``RUN_DIR/adversarial/``; every attack is a resumable run of its own, and
measured records are kept, so an interrupted estimate continues where it stopped.

A workflow: the attacks are training runs of their own, measured by the evaluation, so this sits
above both.
"""

from __future__ import annotations

import os
import shutil
import sys
from collections.abc import Iterable
from pathlib import Path
from typing import Any

from m2td3.errors import M2TD3Error
from m2td3.evaluation.adversarial import returns_under_adversary, worst_of
from m2td3.evaluation.runs import check_evaluation_settings
from m2td3.run_folder import (
    RunFolder,
    TrainConfig,
    exclusive,
    load_adversary,
    load_policy,
    read_config,
    write_json,
)
from m2td3.run_folder.files import read_json
from m2td3.run_folder.layout import Checkpoints
from m2td3.scenarios import ForceScenario, get_scenario
from m2td3.scenarios.spec import scenario_spec
from m2td3.training.loop import train
from m2td3.workflows.evaluate import runs_among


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
    attacks: list[dict[str, Any]] = []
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


def attack_runs(
    run_dirs: Iterable[str | os.PathLike[str]],
    checkpoint: Checkpoints = "last",
    repeats: int = 3,
    steps: int = 2_000_000,
    record_every: int = 100_000,
    episodes: int = 10,
    seed: int = 0,
    progress: bool = False,
) -> list[dict[str, Any]]:
    """The force setting's worst case of one checkpoint (``last`` or a step) of every run
    among and under ``run_dirs`` (found as ``m2td3 evaluate`` finds them)."""
    check_evaluation_settings(2, episodes, seed, None)
    if checkpoint == "all" or (isinstance(checkpoint, list) and len(checkpoint) != 1):
        raise M2TD3Error("--adversary evaluates one checkpoint: give --checkpoints last or STEP")
    step = checkpoint[0] if isinstance(checkpoint, list) else checkpoint
    return [
        estimate_adversarial_worst_case(
            run, step, repeats, steps, record_every, episodes, seed, progress=progress
        )
        for run in runs_among(run_dirs)
    ]
