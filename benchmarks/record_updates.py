"""Digests of every learner after 50 updates: the proof that a rewrite of ``algorithms/`` changed
no computation (issue 29).

For every off-policy learner in ``m2td3.algorithms.ALGORITHMS`` under both presets (``paper``,
``official-code``), and for RARL-TRPO's two TRPO learners (``ON_POLICY``: not an ``Algorithm``
record, so their ``TRPO.update`` is driven directly), this builds the learner on one tiny spec
(``SPEC``, hidden layers of 8), initialises it from a fixed key, and applies 50 updates at steps
1-50 on fixed mini-batches (``batches``: drawn once from one seed). Episode starts fall between
updates (``EPISODE_STARTS``): before odd and even steps, with short and long last-episode lengths
T_last (1000 for the first episode, then 5, 40, 3, 1000, 8); at each the learner's
``on_episode_start`` runs when it has one (the official code's candidate refresh).

What is recorded, as sha256 digests (dtype, shape and bytes):

- ``state``: every leaf of the final ``LearnerState`` (networks, targets, Adam states, candidates,
  frequencies, adversaries, key, losses), by its pytree path;
- ``metrics``: every metric the update returns, over all 50 updates;
- ``record``: the rest of the ``Algorithm`` record on the final state (``act``, ``q1``,
  ``omega_hat``, ``actor_params``, ``actor_vector``, ``actor_template``, ``adversary_params``, and
  ``episode_omega`` / ``step_omega`` before and after T_rand from a fixed generator).

The digests are bit-level and so belong to one JAX/XLA build, backend and processor, with the
thread settings of ``THREADS_ENV`` (the Makefile's): they are stored under
``jax <version> <backend> <processor>`` (``digest_key``) in tests/data/update_digests.json, and
tests/test_update_digests.py compares against the entry of the running machine. The entry
``jax 0.10.2 cpu x86_64+avx+avx2+fma`` was recorded at commit 7f21dbb, before the rewrite of
issue 29; to check another machine, record its entry with ``--write`` at that commit first.

    python benchmarks/record_updates.py            # compare with the stored digests
    python benchmarks/record_updates.py --write    # (re)record this build's entry
    python benchmarks/record_updates.py --commit 7f21dbb   # this build's entry, from 7f21dbb

``--commit REV`` regenerates this machine's entry from a named commit's code: it checks REV out
into a temporary ``git worktree`` and runs this script (the harness as it is here: the same spec,
batches, episode starts and cases) in a process whose ``m2td3`` is REV's
(``PYTHONPATH=<worktree>/src``; this virtual environment's packages and JAX), with
``THREADS_ENV``; the digests it prints are stored under this machine's ``digest_key``, and the
commit and command under ``recorded_from`` (the same file). A commit whose ``TRPOConfig`` has no
``from_hyperparameters`` gets it written out (``trpo_config``), as the harness did before 1f0ecf7.

Almost all of the time is XLA compiling some 80 small programs (about 1 minute on one CPU
core); ``--cache-dir`` keeps the compiled programs in JAX's persistent compilation cache, so a
rerun compiles only what changed. The cache is keyed by the program itself (and the XLA flags),
so a program reused from it computes exactly what a fresh compilation of it would.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import platform
import subprocess
import sys
import tempfile
from pathlib import Path
from typing import Any

import jax
import numpy as np

from m2td3.algorithms import ALGORITHMS, ON_POLICY, EnvSpec, make_algorithm, preset_hyperparameters
from m2td3.algorithms.base import Hyperparameters, transition_layout
from m2td3.algorithms.trpo import TRPO, Rollout, TRPOConfig

DIGESTS = Path(__file__).resolve().parents[1] / "tests" / "data" / "update_digests.json"
PRESETS = ("paper", "official-code")
UPDATES = 50
TOTAL_STEPS = 100  # the run length the ω-noise schedule is relative to: it moves within 50 steps
SEED = 0

#: 3 observations, 2 actions in [-2, 2], a 2-D Ω small enough (L1 diameter 0.6) that candidates
#: closer than d_thre = 0.1 are common, so both refresh tests fire within 50 updates.
SPEC = EnvSpec(
    obs_dim=3,
    action_dim=2,
    max_action=2.0,
    omega_low=np.array([0.0, -0.1]),
    omega_high=np.array([0.3, 0.2]),
    omega_reference=np.array([0.1, 0.0]),
)
#: Small and fast; T_rand = 10 so the samplers are seen on both sides of it, RARL switches
#: protagonist/adversary phases every 10 steps (five phases in 50 updates).
OVERRIDES: dict[str, Any] = {
    "hidden": (8, 8),
    "batch_size": 16,
    "start_steps": 10,
    "rarl_phase_steps": 10,
}
#: step -> T_last: an episode ended just before this update, after T_last steps.
EPISODE_STARTS = {6: 5, 9: 40, 17: 3, 20: 1000, 31: 8, 44: 40}
FIRST_EPISODE_LENGTH = 1000  # T_last before any episode has ended (seed, Appendix A)


#: The thread settings the digests were recorded with (the Makefile's): a multi-threaded Eigen
#: may split a matrix product differently and so round it differently.
THREADS_ENV = {
    "OMP_NUM_THREADS": "1",
    "MKL_NUM_THREADS": "1",
    "OPENBLAS_NUM_THREADS": "1",
    "XLA_FLAGS": "--xla_cpu_multi_thread_eigen=false intra_op_parallelism_threads=1",
}
#: The CPU features that change what XLA's CPU code computes (vector widths, fused multiply-add).
VECTOR_FEATURES = ("avx", "avx2", "fma", "avx512f")


def device_kind() -> str:
    """The processor the compiled programs run on: the vector features of an x86 CPU (XLA
    compiles for the host, and a wider vector sums a reduction in another order), or the
    accelerator's kind."""
    device = jax.devices()[0]
    if device.platform != "cpu":
        return device.device_kind
    cpuinfo = Path("/proc/cpuinfo")
    flags: set[str] = set()
    if cpuinfo.exists():
        for line in cpuinfo.read_text().splitlines():
            if line.startswith("flags"):
                flags = set(line.split(":", 1)[1].split())
                break
    return "+".join([platform.machine(), *(f for f in VECTOR_FEATURES if f in flags)])


def digest_key() -> str:
    """The JAX build, backend and processor the digests belong to (bit-level results are only
    reproducible on the same three)."""
    return f"jax {jax.__version__} {jax.default_backend()} {device_kind()}"


def sha256(value: Any) -> str:
    array = np.asarray(value)
    digest = hashlib.sha256(f"{array.dtype.str} {array.shape}".encode())
    digest.update(np.ascontiguousarray(array).tobytes())
    return digest.hexdigest()


def leaf_digests(tree: Any) -> dict[str, str]:
    """sha256 of every leaf of a pytree, by its path (``.nets.actor``, ``.candidates.opt[0]…``)."""
    leaves, _ = jax.tree_util.tree_flatten_with_path(jax.device_get(tree))
    return {jax.tree_util.keystr(path): sha256(leaf) for path, leaf in leaves}


def batches(spec: EnvSpec, n: int, batch_size: int, seed: int = SEED) -> np.ndarray:
    """(n, batch_size, row) float32 rows in the learners' layout: actions in ±1.5·max_action
    (unclipped ones too), about 10 % terminal rows, ω ~ U(Ω)."""
    rng = np.random.default_rng(seed)
    layout = transition_layout(spec)
    rows = np.zeros((n, batch_size, max(cut.stop for cut in layout.values())), np.float32)
    shape = (n, batch_size)
    rows[..., layout["obs"]] = rng.normal(size=(*shape, spec.obs_dim))
    rows[..., layout["next_obs"]] = rng.normal(size=(*shape, spec.obs_dim))
    bound = 1.5 * spec.max_action
    rows[..., layout["action"]] = rng.uniform(-bound, bound, size=(*shape, spec.action_dim))
    rows[..., layout["reward"]] = rng.normal(size=(*shape, 1))
    rows[..., layout["terminated"]] = (rng.random((*shape, 1)) < 0.1).astype(np.float32)
    rows[..., layout["omega"]] = rng.uniform(
        spec.omega_low, spec.omega_high, (*shape, spec.omega_dim)
    )
    return rows


def hyperparameters(preset: str, name: str) -> Hyperparameters:
    return preset_hyperparameters(preset, name).replace(**OVERRIDES)


def record_off_policy(name: str, preset: str) -> dict[str, dict[str, str]]:
    """50 updates of one ``Algorithm`` with episode starts between them; its digests."""
    algorithm = make_algorithm(name, SPEC, hyperparameters(preset, name), TOTAL_STEPS)
    rows = batches(SPEC, UPDATES, algorithm.hp.batch_size)
    state = algorithm.init(jax.random.PRNGKey(SEED))
    last_episode_length = FIRST_EPISODE_LENGTH
    metrics: dict[str, list[np.ndarray]] = {}
    for step in range(1, UPDATES + 1):
        if step in EPISODE_STARTS:
            last_episode_length = EPISODE_STARTS[step]
            if algorithm.on_episode_start is not None:
                state = algorithm.on_episode_start(state)
        state, out = algorithm.update(
            state, rows[step - 1], np.int32(step), np.int32(last_episode_length)
        )
        for metric, value in jax.device_get(out).items():
            metrics.setdefault(metric, []).append(np.asarray(value))
    return {
        "state": leaf_digests(state),
        "metrics": {metric: sha256(np.stack(values)) for metric, values in metrics.items()},
        "record": record_functions(algorithm, state),
    }


def record_functions(algorithm: Any, state: Any) -> dict[str, str]:
    """The rest of the Algorithm record, on the final state."""
    rng = np.random.default_rng(SEED + 1)
    obs = rng.normal(size=(4, SPEC.obs_dim)).astype(np.float32)
    action = rng.uniform(-SPEC.max_action, SPEC.max_action, (4, SPEC.action_dim))
    omega = rng.uniform(SPEC.omega_low, SPEC.omega_high, (4, SPEC.omega_dim))
    out = {
        "act": sha256(algorithm.act(state.nets.actor, obs)),
        "q1": sha256(algorithm.q1(state, obs, action.astype(np.float32), omega.astype(np.float32))),
        "omega_hat": sha256(np.zeros(0) if (w := algorithm.omega_hat(state)) is None else w),
        "actor_vector": sha256(algorithm.actor_vector(algorithm.actor_params(state))),
    }
    out |= {f"actor_params{k}": v for k, v in leaf_digests(algorithm.actor_params(state)).items()}
    out |= {f"actor_template{k}": v for k, v in leaf_digests(algorithm.actor_template()).items()}
    if algorithm.adversary_params is not None:
        adversary = leaf_digests(algorithm.adversary_params(state))
        out |= {f"adversary_params{k}": v for k, v in adversary.items()}
    start = algorithm.hp.start_steps
    for step in (start, start + 1, UPDATES):  # U(Ω) up to T_rand, the learner's sampler after
        draws = [algorithm.episode_omega(state, rng, step) for _ in range(3)]
        out[f"episode_omega@{step}"] = sha256(
            np.stack([np.full(SPEC.omega_dim, np.nan) if d is None else d for d in draws])
        )
        if algorithm.step_omega is not None:
            draws = [algorithm.step_omega(state, obs[i], rng, step) for i in range(3)]
            out[f"step_omega@{step}"] = sha256(np.stack(draws))
    return out


def trpo_config(hp: Hyperparameters) -> TRPOConfig:
    """As training.onpolicy builds it (written out for a commit before 1f0ecf7, ``--commit``)."""
    if hasattr(TRPOConfig, "from_hyperparameters"):
        return TRPOConfig.from_hyperparameters(hp)
    return TRPOConfig(
        max_kl=hp.trpo_max_kl,
        cg_iterations=hp.trpo_cg_iterations,
        cg_damping=hp.trpo_cg_damping,
        backtrack_steps=hp.trpo_backtrack_steps,
        backtrack_ratio=hp.trpo_backtrack_ratio,
        gae_lambda=hp.trpo_gae_lambda,
        value_lr=hp.trpo_value_lr,
        value_epochs=hp.trpo_value_epochs,
        value_batch=hp.trpo_value_batch,
        init_log_std=hp.trpo_init_log_std,
    )


def rollouts(action_dim: int, n: int, length: int, sign: float, seed: int) -> list[Rollout]:
    """Fixed rollouts: episodes of varying length (some truncated), the last rows padding."""
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(n):
        ends = rng.random(length) < 0.08
        terminated = ends & (rng.random(length) < 0.5)
        mask = np.ones(length, np.float32)
        mask[-5:] = 0.0
        done = ends | (mask == 0)
        out.append(
            Rollout(
                obs=rng.normal(size=(length, SPEC.obs_dim)).astype(np.float32),
                action=rng.normal(size=(length, action_dim)).astype(np.float32),
                reward=(sign * rng.normal(size=length) * mask).astype(np.float32),
                next_obs=rng.normal(size=(length, SPEC.obs_dim)).astype(np.float32),
                terminated=terminated.astype(np.float32),
                done=done.astype(np.float32),
                mask=mask,
            )
        )
    return out


def record_trpo(name: str, preset: str) -> dict[str, dict[str, str]]:
    """RARL-TRPO's protagonist and adversary (as training.onpolicy builds them), each 50 TRPO
    updates on fixed rollouts (the adversary's reward negated)."""
    hp = hyperparameters(preset, name)
    config = trpo_config(hp)
    learners = {
        "protagonist": TRPO(
            SPEC.obs_dim, SPEC.action_dim, SPEC.max_action, tuple(hp.hidden), hp.gamma, config
        ),
        "adversary": TRPO(SPEC.obs_dim, SPEC.omega_dim, 1.0, tuple(hp.hidden), hp.gamma, config),
    }
    k_p, k_a = jax.random.split(jax.random.PRNGKey(SEED))
    keys = {"protagonist": k_p, "adversary": k_a}
    result: dict[str, dict[str, str]] = {"state": {}, "metrics": {}, "record": {}}
    for i, (role, learner) in enumerate(learners.items()):
        update = jax.jit(learner.update)
        state = learner.init(keys[role])
        sign = 1.0 if role == "protagonist" else -1.0
        infos: dict[str, list[np.ndarray]] = {}
        for rollout in rollouts(learner.action_dim, UPDATES, 64, sign, SEED + i):
            state, info = update(state, rollout)
            for metric, value in jax.device_get(info).items():
                infos.setdefault(metric, []).append(np.asarray(value))
        result["state"] |= {f"{role}{k}": v for k, v in leaf_digests(state).items()}
        result["metrics"] |= {f"{role}.{m}": sha256(np.stack(v)) for m, v in infos.items()}
        obs = np.random.default_rng(SEED + 1).normal(size=(4, SPEC.obs_dim)).astype(np.float32)
        result["record"][f"{role}.mean"] = sha256(learner.mean(state.policy, obs))
        params = leaf_digests(learner.actor_params(state.policy))
        result["record"] |= {f"{role}.actor_params{k}": v for k, v in params.items()}
    return result


def cases() -> list[str]:
    """``algorithm/preset`` for every learner in the registry and both presets."""
    return [f"{name}/{preset}" for name in (*ALGORITHMS, *ON_POLICY) for preset in PRESETS]


def record(case: str) -> dict[str, dict[str, str]]:
    name, preset = case.split("/")
    return record_trpo(name, preset) if name in ON_POLICY else record_off_policy(name, preset)


def stored(path: Path = DIGESTS) -> dict[str, Any]:
    return json.loads(path.read_text()) if path.exists() else {}


ROOT = Path(__file__).resolve().parents[1]


def git(*args: str) -> str:
    out = subprocess.run(["git", *args], cwd=ROOT, capture_output=True, text=True)
    if out.returncode != 0:
        raise SystemExit(f"git {' '.join(args)}: {out.stderr.strip()}")
    return out.stdout.strip()


#: Stands for the result file in :func:`run_at_commit`'s command.
RESULT = "{result}"


def run_at_commit(
    commit: str, command: list[str], what: str, threads_env: dict[str, str]
) -> dict[str, Any]:
    """Run ``command`` (a Python script's path and arguments, :data:`RESULT` standing for the
    JSON file it writes) in a process whose ``m2td3`` is ``commit``'s (a temporary worktree);
    returns that file's record with the full commit. ``what`` names the work in errors."""
    full = git("rev-parse", "--verify", f"{commit}^{{commit}}")
    with tempfile.TemporaryDirectory(prefix="at-commit-") as folder:
        tree = Path(folder) / "tree"
        git("worktree", "add", "--detach", str(tree), full)
        try:
            result = Path(folder) / "result.json"
            # PYTHONPATH comes before the editable install's path entry, so that commit's
            # ``m2td3`` is imported; the packages stay this environment's.
            env = {**os.environ, **threads_env, "PYTHONPATH": str(tree / "src")}
            argv = [sys.executable, *(str(result) if a == RESULT else a for a in command)]
            out = subprocess.run(argv, cwd=folder, env=env, capture_output=True, text=True)
            if out.returncode != 0:
                tail = "\n".join(out.stderr.strip().splitlines()[-15:])
                raise SystemExit(f"{commit}'s code did not run the {what}:\n{tail}")
            data = json.loads(result.read_text())
        finally:
            git("worktree", "remove", "--force", str(tree))
        if Path(data["m2td3"]) != (tree / "src" / "m2td3").resolve():
            raise SystemExit(f"the {what} imported m2td3 from {data['m2td3']}, not {commit}")
    return {"commit": full, **data}


def digests_at(commit: str, chosen: list[str], cache_dir: Path | None) -> dict[str, Any]:
    """Run ``--here`` in a process whose ``m2td3`` is ``commit``'s (a temporary worktree)."""
    command = [str(Path(__file__).resolve()), "--here", RESULT]
    if cache_dir is not None:
        command += ["--cache-dir", str(cache_dir)]
    return run_at_commit(commit, [*command, *chosen], "updates", THREADS_ENV)


def differences(expected: dict[str, dict[str, str]], got: dict[str, dict[str, str]]) -> list[str]:
    """What differs between two records of one case: '<part> <name>' (missing or extra too)."""
    out = []
    for part in sorted(set(expected) | set(got)):
        a, b = expected.get(part, {}), got.get(part, {})
        out += [f"{part} {name}" for name in sorted(set(a) | set(b)) if a.get(name) != b.get(name)]
    return out


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--write", action="store_true", help="store this build's digests")
    parser.add_argument(
        "--commit", help="store this build's digests as that commit's code computes them"
    )
    parser.add_argument("--here", type=Path, help=argparse.SUPPRESS)  # (--commit's child)
    parser.add_argument("--digests", type=Path, default=DIGESTS, help="the digest file")
    parser.add_argument("--cache-dir", type=Path, help="JAX's persistent compilation cache")
    parser.add_argument("cases", nargs="*", help="algorithm/preset (default: every one)")
    args = parser.parse_args()
    if args.cache_dir is not None:
        jax.config.update("jax_compilation_cache_dir", str(args.cache_dir))
        jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
        jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)
    unlike = [k for k, v in THREADS_ENV.items() if os.environ.get(k) != v]
    if unlike:
        print(f"note: {', '.join(unlike)} differ from THREADS_ENV; the digests may too", flush=True)
    chosen = args.cases or cases()
    if args.here is not None:
        import m2td3

        made = {case: record(case) for case in chosen}
        origin = str(Path(m2td3.__file__).resolve().parent)
        args.here.write_text(json.dumps({"m2td3": origin, "digests": made}) + "\n")
        return 0
    if args.commit is not None:
        made = digests_at(args.commit, chosen, args.cache_dir)
        data = stored(args.digests)
        key = digest_key()
        entry = data.get(key, {})
        from_commit = data.get("recorded_from", {}).get(key, {})
        if set(chosen) != set(cases()) and entry and from_commit.get("commit") != made["commit"]:
            raise SystemExit(f"{key} holds digests of another commit; record every case")
        data[key] = dict(sorted({**entry, **made["digests"]}.items()))
        data.setdefault("recorded_from", {})[key] = {
            "commit": made["commit"],
            "command": f"python benchmarks/record_updates.py --commit {args.commit}",
        }
        args.digests.parent.mkdir(parents=True, exist_ok=True)
        args.digests.write_text(json.dumps(data, indent=1, sort_keys=True) + "\n")
        for case in chosen:
            digests = made["digests"][case]
            print(f"{case}: recorded {sum(len(part) for part in digests.values())} digests")
        print(f"wrote {args.digests} [{key}] from {made['commit'][:7]}")
        return 0
    data = stored(args.digests)
    entry = data.get(digest_key(), {})
    failed = 0
    for case in chosen:
        got = record(case)
        if args.write:
            entry[case] = got
            print(f"{case}: recorded {sum(len(part) for part in got.values())} digests")
            continue
        if case not in entry:
            print(f"{case}: no stored digests for {digest_key()}")
            failed += 1
            continue
        diff = differences(entry[case], got)
        failed += bool(diff)
        print(f"{case}: " + ("identical" if not diff else "DIFFERS in " + ", ".join(diff)))
    if args.write:
        data[digest_key()] = dict(sorted(entry.items()))
        data.get("recorded_from", {}).pop(digest_key(), None)  # this checkout's code, not a commit
        args.digests.parent.mkdir(parents=True, exist_ok=True)
        args.digests.write_text(json.dumps(data, indent=1, sort_keys=True) + "\n")
        print(f"wrote {args.digests} [{digest_key()}]")
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
