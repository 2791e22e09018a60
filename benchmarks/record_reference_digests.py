"""Reference digests: single-seed training bit-identical to the code before the run-folder and loop
rewrite (issues 10 and 15), on whatever JAX and processor the check runs on (issue 32).

Five tiny trainings (``CASES``: InvertedPendulum-1, seed 3, 600 steps, hidden layers of 16; see
``train_config``) end in four flat network vectors (actor, actor target, critic, critic target);
their bytes, concatenated, give one sha256 per case (``final_network_digest``).
tests/test_reference_digest.py trains the same five with the current code and compares with the
digests that commit ``REFERENCE_COMMIT`` (86fb2a9) computed.

The digests are bit-level: XLA compiles for the host processor (a wider vector unit sums a
reduction in another order) and a JAX release may round differently. So they are stored in
tests/data/reference_digests.json under the key of benchmarks/record_updates.py
(``digest_key``: ``jax <version> <backend> <processor>``), each entry with the commit that made
it. This command regenerates this machine's entry from a named commit:

    python benchmarks/record_reference_digests.py --commit 86fb2a9

It checks the commit out into a temporary ``git worktree``, runs the five trainings with that
commit's code (``PYTHONPATH=<worktree>/src``; this virtual environment's packages and JAX) in a
process with the Makefile's thread settings, computes the digests as the test does, writes them
under this machine's key and removes the worktree. ``--here`` computes them with the ``m2td3`` on
the import path instead (what the worktree process runs) and prints them.

Hyperparameters added after 86fb2a9 (``ADDED_LATER``: D8, D9 of the ``official-code`` preset) are
set to the values that reproduce what that commit trained; a commit that does not know one is run
without it (it has no such choice to make).
"""

from __future__ import annotations

import argparse
import dataclasses
import hashlib
import json
import sys
import tempfile
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
DIGESTS = ROOT / "tests" / "data" / "reference_digests.json"
#: The last commit before the run-folder and loop rewrite: the behaviour the digests pin.
REFERENCE_COMMIT = "86fb2a9"
REGENERATE = f"python benchmarks/record_reference_digests.py --commit {REFERENCE_COMMIT}"
CASES = (
    "m2td3/official-code",
    "m2td3/paper",
    "rarl-ddpg/paper",
    "soft-m2td3/paper",
    "td3/paper",
)
OVERRIDES: dict[str, Any] = {
    "start_steps": 200,
    "batch_size": 32,
    "hidden": (16, 16),
    "rarl_phase_steps": 150,
}
#: D8 and D9, deliberate changes of the official-code preset after 86fb2a9, turned back off.
ADDED_LATER: dict[str, Any] = {"action_noise_shared": False, "reset_seed": "per_episode"}
NETWORKS = ("actor", "actor_target", "critic", "critic_target")


def train_config(name: str) -> Any:
    """The ``TrainConfig`` of one case, built with the ``m2td3`` on the import path (the current
    code or an older commit's)."""
    try:
        from m2td3.run_folder import TrainConfig
    except ImportError:  # where it lived up to the run-folder rewrite (86fb2a9)
        from m2td3.training.config import TrainConfig  # type: ignore[no-redef]
    from m2td3.algorithms import Hyperparameters

    known = {f.name for f in dataclasses.fields(Hyperparameters)}
    algorithm, preset = name.split("/")
    overrides = {**OVERRIDES, **{k: v for k, v in ADDED_LATER.items() if k in known}}
    return TrainConfig.create(
        "InvertedPendulum-1",
        algorithm,
        seed=3,
        preset=preset,
        steps=600,
        checkpoint_interval=300,
        log_interval=100,
        overrides=overrides,
    )


def final_network_digest(name: str, run_dir: Path) -> str:
    """sha256 of the final actor, actor target, critic and critic target (flat float32
    vectors), trained into ``run_dir``."""
    import jax
    import numpy as np

    from m2td3.training.loop import train

    nets = jax.device_get(train(train_config(name), run_dir).state.nets)
    digest = hashlib.sha256()
    for part in NETWORKS:
        digest.update(np.asarray(getattr(nets, part)).tobytes())
    return digest.hexdigest()


def digests_here(names: list[str]) -> dict[str, Any]:
    """The digests of ``names`` with the ``m2td3`` on the import path, and which one that was."""
    import m2td3
    from m2td3.algorithms import Hyperparameters

    known = {f.name for f in dataclasses.fields(Hyperparameters)}
    with tempfile.TemporaryDirectory() as folder:
        digests = {name: final_network_digest(name, Path(folder) / name) for name in names}
    return {
        "m2td3": str(Path(m2td3.__file__).resolve().parent),
        "without": sorted(k for k in ADDED_LATER if k not in known),
        "digests": digests,
    }


def stored() -> dict[str, Any]:
    return json.loads(DIGESTS.read_text()) if DIGESTS.exists() else {}


def digests_at(commit: str, names: list[str], threads_env: dict[str, str]) -> dict[str, Any]:
    """Run ``--here`` in a process whose ``m2td3`` is ``commit``'s (a temporary worktree)."""
    import record_updates  # the worktree runner, shared with the update digests

    command = [str(Path(__file__).resolve()), "--here", "--out", record_updates.RESULT, *names]
    return record_updates.run_at_commit(commit, command, "trainings", threads_env)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--commit", default=REFERENCE_COMMIT, help="the code that makes them")
    parser.add_argument("--here", action="store_true", help="use the m2td3 on the import path")
    parser.add_argument("--out", type=Path, help="with --here: write the JSON there")
    parser.add_argument("cases", nargs="*", help="algorithm/preset (default: every one)")
    args = parser.parse_args()
    names = args.cases or list(CASES)
    if args.here:
        text = json.dumps(digests_here(names), indent=1)
        if args.out is not None:
            args.out.write_text(text + "\n")
        else:
            print(text)
        return 0

    if __package__:
        from benchmarks import record_updates
    else:  # run as a script: its folder is first on sys.path
        import record_updates  # the key and thread settings of the update digests, shared

    key = record_updates.digest_key()
    made = digests_at(args.commit, names, record_updates.THREADS_ENV)
    data = stored()
    entry = data.get(key, {})
    digests = made["digests"]
    if set(digests) != set(CASES):  # a few cases: kept beside the others only from one commit
        if entry and entry["commit"] != made["commit"]:
            raise SystemExit(f"{key} holds digests of {entry['commit'][:7]}; record every case")
        digests = {**entry.get("digests", {}), **digests}
    data[key] = {
        "commit": made["commit"],
        "command": f"python benchmarks/record_reference_digests.py --commit {args.commit}",
        # ADDED_LATER hyperparameters the commit does not have: it was run without them.
        "hyperparameters_not_in_commit": made["without"],
        "digests": dict(sorted(digests.items())),
    }
    DIGESTS.parent.mkdir(parents=True, exist_ok=True)
    DIGESTS.write_text(json.dumps(data, indent=1, sort_keys=True) + "\n")
    for name in names:
        print(f"{name}: {made['digests'][name]}")
    print(f"wrote {DIGESTS} [{key}] from {made['commit'][:7]}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
