"""Helpers shared by several test modules: tiny specs, hand-built replay rows and batches, a
critic with a known Q, and a probe fit driven through a learner's pure functions."""

from __future__ import annotations

import contextlib
import os
import subprocess
import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from m2td3.algorithms import EnvSpec, Hyperparameters, make_algorithm, preset_hyperparameters
from m2td3.algorithms.base import Batch, transition_layout
from m2td3.algorithms.td3 import Learner
from m2td3.run_folder import RunFolder, TrainConfig
from m2td3.run_folder.state import LEARNER

#: obs 2-d, action 1-d in [-1, 1], ω ∈ [0, 5] with reference 1.
SPEC_1D = EnvSpec(2, 1, 1.0, np.array([0.0]), np.array([5.0]), np.array([1.0]))
SPEC_2D = EnvSpec(2, 1, 1.0, np.array([0.0, 0.0]), np.array([5.0, 5.0]), np.array([1.0, 1.0]))
SMALL = dict(hidden=(8, 8), start_steps=10)

PROBE_HP = Hyperparameters(
    hidden=(32, 32), lr_actor=1e-3, lr_critic=1e-3, lr_omega=1e-2, start_steps=0
)


def transition_rows(spec, obs, action, reward, next_obs, terminated, omega) -> np.ndarray:
    """Replay rows in the learners' layout (what the loop's buffer would hold)."""
    layout = transition_layout(spec)
    rows = np.zeros((len(obs), max(c.stop for c in layout.values())), np.float32)
    for name, value in dict(
        obs=obs,
        action=action,
        reward=reward[:, None],
        next_obs=next_obs,
        terminated=terminated[:, None],
        omega=omega,
    ).items():
        rows[:, layout[name]] = value
    return rows


def fit(algorithm, rows: np.ndarray, updates: int, seed: int = 0):
    """``updates`` learner updates on mini-batches drawn from fixed rows; the final state."""
    state = algorithm.init(jax.random.PRNGKey(seed))
    rng = np.random.default_rng(seed)
    for t in range(1, updates + 1):
        batch = rows[rng.integers(0, len(rows), size=algorithm.hp.batch_size)]
        state, _ = algorithm.update(state, batch, np.int32(t), np.int32(1))
    return state


def maximin_probe_action(name: str, updates: int = 3000, seed: int = 0) -> float:
    """The learned action on r(a, ω) = -(a - ω³)², ω ∈ [0, 1], terminal. The worst case
    min_ω r is maximised at a* = 0.5 (value -0.25); the average over U(Ω) is maximised at
    a = E[ω³] = 1/4."""
    spec = EnvSpec(1, 1, 1.0, np.array([0.0]), np.array([1.0]), np.array([0.5]))
    rng = np.random.default_rng(seed)
    n = 20_000
    obs = np.ones((n, 1))
    action = rng.uniform(-1, 1, size=(n, 1))
    omega = rng.uniform(0, 1, size=(n, 1))
    reward = -((action[:, 0] - omega[:, 0] ** 3) ** 2)
    rows = transition_rows(spec, obs, action, reward, obs, np.ones(n), omega)
    hp = preset_hyperparameters("paper", name).replace(
        hidden=PROBE_HP.hidden,
        lr_actor=PROBE_HP.lr_actor,
        lr_critic=PROBE_HP.lr_critic,
        lr_omega=PROBE_HP.lr_omega,
        start_steps=0,
    )
    algorithm = make_algorithm(name, spec, hp, 10_000)
    state = fit(algorithm, rows, updates, seed)
    return float(np.asarray(algorithm.act(state.nets.actor, np.ones((1, 1), np.float32)))[0, 0])


def make_batch(n: int, spec: EnvSpec, omega_value: float, seed: int = 0) -> Batch:
    """Random observations, zero actions and rewards, every ω equal to ``omega_value``."""
    rng = np.random.default_rng(seed)
    return Batch(
        obs=jnp.asarray(rng.normal(size=(n, spec.obs_dim)), jnp.float32),
        action=jnp.zeros((n, spec.action_dim), jnp.float32),
        reward=jnp.zeros((n,), jnp.float32),
        next_obs=jnp.asarray(rng.normal(size=(n, spec.obs_dim)), jnp.float32),
        terminated=jnp.zeros((n,), jnp.float32),
        omega=jnp.full((n, spec.omega_dim), omega_value, jnp.float32),
    )


def linear_critic(learner: Learner, obs_dim: int) -> jax.Array:
    """Critic weights giving Q(s, a, ω) = a - ω on a ∈ [-1, 1], ω ∈ [0, 5] (ReLU-exact)."""
    h1, h2 = learner.hp.hidden
    n_in = obs_dim + 2
    w0 = np.zeros((n_in, h1), np.float32)
    b0 = np.zeros(h1, np.float32)
    w0[obs_dim, 0], b0[0] = 1.0, 10.0  # unit 0: a + 10 > 0
    w0[obs_dim + 1, 1] = 1.0  # unit 1: ω ≥ 0
    w1 = np.zeros((h1, h2), np.float32)
    w1[0, 0] = w1[1, 1] = 1.0
    w2 = np.zeros((h2, 1), np.float32)
    w2[0, 0], w2[1, 0] = 1.0, -1.0
    tree = {
        "params": {
            "MLP_0": {
                "dense_0": {"kernel": w0, "bias": b0},
                "dense_1": {"kernel": w1, "bias": np.zeros(h2, np.float32)},
                "dense_2": {"kernel": w2, "bias": np.array([-10.0], np.float32)},
            }
        }
    }
    flat = learner.critic_flat.ravel(jax.tree.map(jnp.asarray, tree))
    return jnp.stack([flat, flat])


def fake_evaluated_run(root, name: str, config, worst: float, average=None, reference=None):
    """A finished run folder with a config, a run summary and an evaluation summary only (what
    a report reads)."""
    from m2td3.run_folder import RunFolder, write_json

    run = RunFolder(root / name)
    write_json(run.config, config.to_json())
    write_json(run.summary, {"steps": config.steps, "episodes": 1, "last_episode_returns": []})
    last = {
        "step": config.steps,
        "worst": worst,
        "average": worst + 1 if average is None else average,
        "reference": worst + 2 if reference is None else reference,
        "worst_omega": [1.0],
        "scenario": config.scenario,
        "policy_sha256": "0" * 64,
        "points_per_dim": 10,
        "episodes": 30,
        "seed": 0,
    }
    summary = {"scenario": config.scenario, "algorithm": config.algorithm, "seed": config.seed}
    summary |= {"preset": config.preset, "checkpoints": [last], "last": last, "search": None}
    write_json(run.evaluation_summary, summary)
    return run.root


_HOLD_LOCK = """
import sys
from m2td3.run_folder import exclusive
with exclusive(sys.argv[1], "run folder"):
    print("locked", flush=True)
    sys.stdin.readline()
"""


@contextlib.contextmanager
def lock_held_by_another_process(lock_file):
    """Another live process holds ``lock_file`` for the block; yields that process."""
    holder = subprocess.Popen(
        [sys.executable, "-c", _HOLD_LOCK, str(lock_file)],
        stdin=subprocess.PIPE,
        stdout=subprocess.PIPE,
        text=True,
    )
    try:
        assert holder.stdout.readline().strip() == "locked"
        yield holder
    finally:
        holder.kill()
        holder.wait()


# -- tiny real training runs ---------------------------------------------------------------------
TINY = {"start_steps": 200, "hidden": (32, 32), "buffer_size": 5000}


def tiny_config(algorithm="m2td3", scenario="InvertedPendulum-1", steps=900, **kw) -> TrainConfig:
    return TrainConfig.create(
        scenario,
        algorithm,
        seed=kw.pop("seed", 3),
        steps=steps,
        checkpoint_interval=kw.pop("checkpoint_interval", 300),
        state_interval=kw.pop("state_interval", 250),
        log_interval=kw.pop("log_interval", 100),
        overrides={**TINY, **kw},
    )


def final_state_bytes(run_dir: Path) -> bytes:
    return (RunFolder(run_dir).latest_state_dir() / LEARNER).read_bytes()


def without_rates(records):
    return [{k: v for k, v in r.items() if k != "steps_per_second"} for r in records]


def run_cli(args: list[str], capsys, monkeypatch) -> tuple[int, str, str]:
    """``m2td3 ARGS`` in process: (exit status, stdout, stderr)."""
    import pytest

    from m2td3.cli import main

    monkeypatch.setattr(sys, "argv", ["m2td3", *args])
    with pytest.raises(SystemExit) as exited:
        main()
    out = capsys.readouterr()
    return int(exited.value.code or 0), out.out, out.err


def no_digests_for_this_platform(what: str, key: str) -> None:
    """A digest test on a platform (JAX build, processor) with no recorded entry: skip with the one
    line that says how to record one, or fail under CI (``CI=true``), where a missing entry must
    not silently turn the bit-identity check off (issue 32). Bit-level results belong to one JAX
    build and processor, so a contributor's laptop or a newer Python (another JAX) has none until
    it records its own from a known-good commit (issue 42)."""
    import pytest

    line = (
        f"no {what} digests recorded for '{key}': record this platform's with `make digests` "
        "(it checks the known-good commits out into temporary worktrees)"
    )
    if os.environ.get("CI", "").lower() in ("1", "true", "yes"):
        pytest.fail(line, pytrace=False)
    pytest.skip(line)
