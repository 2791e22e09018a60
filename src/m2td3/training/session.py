"""What one training process records about itself in the run folder, and where else it reports:
its provenance (``provenance.json``: how it was started, the versions, the checkout, the machine,
the time), the run's tags, and the experiment tracker the run reports to (docs/run-folder.md)."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from m2td3.errors import M2TD3Error
from m2td3.run_folder import RunFolder, TrainConfig
from m2td3.run_folder.provenance import read_provenance, record_session, set_tracking
from m2td3.run_folder.tracking import MlflowTracker, SafeTracker, open_tracker


def tracking_for(run: RunFolder, requested: Mapping[str, Any] | None) -> dict[str, Any] | None:
    """The tracker this session reports to: the one the run already reports to (a resume
    continues the same tracked run; asking for another kind is refused), else the one asked."""
    recorded = read_provenance(run.root).get("tracking") if run.root.is_dir() else None
    if recorded is None:
        return None if requested is None else dict(requested)
    if requested is not None and requested["kind"] != recorded.get("kind"):
        raise M2TD3Error(
            f"{run.root} reports to {recorded.get('kind')} already; resume it without --track "
            f"or with --track {recorded.get('kind')}"
        )
    return dict(recorded)


def report_checkpoints(tracker: SafeTracker | None, run: RunFolder, paths: Sequence[Path]) -> None:
    """The checkpoints' SHA-256 as the manifest records them, to the tracked run (if any)."""
    if tracker is None:
        return
    manifest = run.manifest()
    for path in paths:
        if (key := run.key(path)) in manifest:
            tracker.checkpoint(key, manifest[key])


def open_session(
    run: RunFolder,
    config: TrainConfig,
    event: str,
    *,
    tags: Sequence[str] = (),
    track: Mapping[str, Any] | None = None,
    **details: Any,
) -> SafeTracker | None:
    """Record this process as a session of the run (``event``: train, resume, extend) and open
    its tracked run, when it has one; a tracker that cannot start is one line, and the run trains
    untracked."""
    settings = tracking_for(run, track)
    data = record_session(run.root, event, tags=tags, tracking=settings, steps=config.steps,
                          **details)  # fmt: skip
    if settings is None:
        return None
    safe = SafeTracker(None)
    try:
        tracker = open_tracker(run.root, settings, config=config.to_json(), tags=data["tags"],
                               training=True)  # fmt: skip
    except Exception as error:
        safe.tracker = None
        import sys

        print(f"--track {settings['kind']}: could not start ({type(error).__name__}: {error}); "
              "training goes on untracked", file=sys.stderr)  # fmt: skip
        return safe
    if isinstance(tracker, MlflowTracker) and settings.get("run_id") != tracker.run_id:
        set_tracking(run.root, {**settings, "run_id": tracker.run_id})  # before any evaluation
    safe.tracker = tracker
    return safe
