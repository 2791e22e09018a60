"""A run folder's files checked against their checksum manifest, as ``m2td3 verify`` runs it,
or a manifest made for a folder that has none (docs/run-folder.md)."""

from __future__ import annotations

import os
from pathlib import Path

from m2td3.errors import M2TD3Error
from m2td3.run_folder import RunFolder, TrainConfig, exclusive, read_json


def verify(run_dir: str | os.PathLike[str]) -> int:
    """Every recorded file of the run matches its SHA-256; returns how many were checked
    (one line naming every mismatch otherwise)."""
    run = _run(run_dir)
    problems = run.check_all()
    if problems:
        raise M2TD3Error(f"{run_dir}: {'; '.join(problems)}")
    return len(run.manifest())


def rebuild_manifest(run_dir: str | os.PathLike[str]) -> tuple[list[str], list[str], int]:
    """Record the SHA-256 of the run's files as they are now; returns the keys recorded, the
    keys left out (checkpoints beyond the run's steps) and the run's steps."""
    run = _run(run_dir)
    config = TrainConfig.from_json(read_json(run.config, "run config"), str(run.config))
    with exclusive(run.lock_file, "run folder"):
        recorded, skipped = run.rebuild_manifest(config.steps)
    return list(recorded), list(skipped), config.steps


def _run(run_dir: str | os.PathLike[str]) -> RunFolder:
    run = RunFolder(Path(run_dir))
    if not run.is_run():
        raise M2TD3Error(f"no run folder at {run_dir} (no config.json)")
    return run


def manifest_lines(run_dir: str | os.PathLike[str]) -> list[str]:
    """:func:`rebuild_manifest`, said as ``m2td3 verify --rebuild-manifest`` says it."""
    recorded, skipped, steps = rebuild_manifest(run_dir)
    return [
        f"recorded {len(recorded)} files of {run_dir} as they are now ({', '.join(recorded)})",
        "not checked: whether any of them changed before now (there was no earlier record); "
        "from here on any change is detected",
        *(f"not recorded: {key} (beyond the run's {steps:,} steps)" for key in skipped),
    ]


def provenance_notes(run_dir: str | os.PathLike[str]) -> list[str]:
    """What ``m2td3 verify`` says of the run's provenance: each library version, Python or
    processor recorded by its latest training session that differs here (a resume or an
    evaluation here may not reproduce its bits), and a session that ran under other versions
    than the run's first."""
    from m2td3.run_folder.provenance import LIBRARIES, read_provenance, version_differences

    sessions = read_provenance(_run(run_dir).root)["sessions"]
    if not sessions:
        return [f"{run_dir}: no provenance recorded (a run made before m2td3 recorded it)"]
    notes = [
        f"{run_dir}: recorded {line}: a resume or evaluation here may give other bits"
        for line in version_differences(sessions[-1])
    ]
    first = sessions[0].get("versions") or {}
    for number, session in enumerate(sessions[1:], 2):
        versions = session.get("versions") or {}
        changed = [f"{n} {first.get(n)} → {versions.get(n)}" for n in LIBRARIES
                   if n in first and n in versions and first[n] != versions[n]]  # fmt: skip
        if changed:
            notes.append(
                f"{run_dir}: session {number} ({session.get('event')}) ran under other versions "
                f"than the first: {', '.join(changed)}"
            )
    return notes
