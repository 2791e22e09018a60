"""The authors' agent (akimotolab/M2TD3, a checkout the user gives) as the benchmarks use it:
its hydra config composed from the checkout's yaml files, its agent class, and its saved policy.
One module, imported by ``compare_official.py`` (learning runs and grading) and
``official_updates.py`` (update-by-update agreement); neither imports the other's internals."""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Any

import numpy as np

from m2td3.scenarios import get_scenario

#: Our scenario -> (their algorithm config, class module, class name) and environment config.
OFFICIAL_ALGORITHMS = {
    "m2td3": ("m2td3", "M2TD3.m2td3", "M2TD3"),
    "soft-m2td3": ("soft_m2td3", "SOFT_M2TD3.soft_m2td3", "SoftM2TD3"),
}
OFFICIAL_ENVIRONMENTS = {
    "Ant-1": "Antv2-1_3",
    "HalfCheetah-1": "HalfCheetahv2-1_4",
    "Hopper-1": "Hopperv2-1_3",
    "HumanoidStandup-1": "HumanoidStandupv2-1_16",
    "InvertedPendulum-1": "InvertedPendulumv2-1_31",
    "SmallHalfCheetah-1": "HalfCheetahv2-1_3",
    "SmallHopper-1": "Hopperv2-1_2",
    "Walker-1": "Walker2dv2-1_4",
}


def _number(value: Any) -> Any:
    """PyYAML reads ``1e5`` and ``3e-4`` as strings (YAML 1.1 wants a dot); OmegaConf, which
    their code uses, reads them as floats. Do the same."""
    if isinstance(value, str):
        try:
            return float(value)
        except ValueError:
            return value
    if isinstance(value, dict):
        return {k: _number(v) for k, v in value.items()}
    if isinstance(value, list):
        return [_number(v) for v in value]
    return value


def official_config(
    official_dir: Path, scenario: str, algorithm: str, steps: int, start_steps: int, seed: int
) -> dict[str, Any]:
    """Their hydra config, composed by hand from the checkout's yaml files."""
    import yaml

    if scenario not in OFFICIAL_ENVIRONMENTS:
        raise SystemExit(f"--scenario: one of {', '.join(OFFICIAL_ENVIRONMENTS)}, got {scenario!r}")
    if algorithm not in OFFICIAL_ALGORITHMS:
        raise SystemExit(f"--algorithm: one of {', '.join(OFFICIAL_ALGORITHMS)}, got {algorithm!r}")
    configs = official_dir / "configs"

    def load(relative: str) -> dict[str, Any]:
        path = configs / relative
        if not path.exists():
            raise SystemExit(f"{path} not found: is --official-dir a checkout of M2TD3?")
        return _number(yaml.safe_load(path.read_text()))

    default = load("default.yaml")
    config = {
        "network": default["network"],
        "system": {**default["system"], "seed": int(seed), "device": "cpu"},
        "algorithm": load(f"algorithm/{OFFICIAL_ALGORITHMS[algorithm][0]}.yaml"),
        "environment": load(f"environment/{OFFICIAL_ENVIRONMENTS[scenario]}.yaml"),
        "evaluation": load("evaluation/eval.yaml"),
    }
    config["algorithm"]["start_steps"] = int(start_steps)
    config["algorithm"]["max_steps"] = int(steps)
    omega = get_scenario(scenario).uncertainty_set
    theirs = config["environment"]
    if not (
        np.allclose(theirs["change_param_min"], omega.low)
        and np.allclose(theirs["change_param_max"], omega.high)
    ):
        raise SystemExit(
            f"their Ω [{theirs['change_param_min']}, {theirs['change_param_max']}] differs from "
            f"{scenario}'s [{omega.low.tolist()}, {omega.high.tolist()}]"
        )
    return config


def import_official(official_dir: Path, algorithm: str):
    """The agent class only; their ``utils`` package comes along (it has no ``__init__``)."""
    import importlib

    sys.path.insert(0, str(official_dir.resolve()))
    _, module, name = OFFICIAL_ALGORITHMS[algorithm]
    return getattr(importlib.import_module(module), name)


def save_official_policy(agent: Any, path: Path) -> None:
    state = {k: v.detach().cpu().numpy() for k, v in agent.policy_network.state_dict().items()}
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(".tmp.npz")
    np.savez(tmp, **state)
    tmp.replace(path)


def load_official_policy(
    official_dir: Path, path: Path, dims: tuple[int, int, float], network: dict[str, Any]
):
    """The saved policy (their ``PolicyNetwork``) as ``act(obs_batch) -> action_batch``, no noise.
    ``dims`` is (obs_dim, action_dim, max_action)."""
    import torch

    sys.path.insert(0, str(official_dir.resolve()))
    from utils.network import PolicyNetwork

    obs_dim, action_dim, max_action = dims
    policy = PolicyNetwork(
        obs_dim,
        action_dim,
        int(network["policy_hidden_num"]),
        int(network["policy_hidden_size"]),
        max_action,
        torch.device("cpu"),
    )
    with np.load(path, allow_pickle=False) as data:
        policy.load_state_dict({k: torch.from_numpy(data[k]) for k in data.files})
    policy.eval()

    def act(obs: np.ndarray) -> np.ndarray:
        with torch.no_grad():
            batch = torch.as_tensor(np.asarray(obs, np.float32)).view(-1, obs_dim)
            out = policy(batch).numpy()
        return out[0] if np.ndim(obs) == 1 else out

    return act
