"""A run's records mirrored to an experiment tracker: ``m2td3 train --track wandb|mlflow``
(``m2td3.train(track=...)``), docs/run-folder.md.

The tracker is fed by the same records as ``metrics.jsonl`` and TensorBoard, at the same steps
and under the same names (``train/critic_loss``, ``train/candidate_omega/2/torso_mass`` for
ω̂_2, ``train/candidate_prob/2`` for p_2, ``episode/return``, ``eval/R_worst``): the training
loop's logger sends each record as it writes it, and every evaluation of the run (the background
one of ``--evaluate-every``, a later ``m2td3 evaluate`` or ``Run.evaluate``, in any process)
sends its ``eval`` records as it appends them. The tracked run is named in the run's
``provenance.json`` (its kind, id and where it lives), so a resume, an evaluation and a seed's
later runs all report to the same tracked run; the config, the tags and each checkpoint's
SHA-256 go to it too.

- W&B: online when this machine is logged in (``WANDB_API_KEY`` or ``wandb login``) and
  ``WANDB_MODE`` does not say otherwise, else offline (W&B's files in ``wandb/`` under the
  working folder the run started in, or under the folder given as the tracking URI; ``wandb
  sync`` uploads them later). Nothing is sent from an offline run.
- MLflow: the tracking URI given, else ``MLFLOW_TRACKING_URI``, else a file store ``mlruns/`` in
  the working folder (made absolute when the run starts, so every later process finds it).

Nothing a tracker does reaches the training: it sees copies of logged values, and a tracker that
fails while a run trains is reported in one line and dropped (the run's own files hold every
record).
"""

from __future__ import annotations

import os
import secrets
import sys
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from m2td3.errors import M2TD3Error
from m2td3.run_folder.statistics import STATISTICS

TRACKERS = ("wandb", "mlflow")
#: The W&B project and the MLflow experiment a run reports to (unless the environment names one).
DEFAULT_PROJECT = "m2td3"
#: The extra that installs each tracker (pyproject.toml).
EXTRAS = {"wandb": "wandb", "mlflow": "mlflow"}


def check_tracking(kind: str | None, uri: str | os.PathLike[str] | None = None) -> dict | None:
    """The tracking settings of a new run, checked before any folder exists: a known tracker,
    installed; None when ``kind`` is None. ``uri``: MLflow's tracking URI, or W&B's folder."""
    if kind is None:
        if uri is not None:
            raise M2TD3Error("a tracking URI is for --track wandb|mlflow; give --track too")
        return None
    if kind not in TRACKERS:
        raise M2TD3Error(f"track takes {' or '.join(TRACKERS)} (lower case), got {kind!r}")
    _import(kind)
    if kind == "mlflow":
        given = os.fspath(uri) if uri is not None else os.environ.get("MLFLOW_TRACKING_URI")
        return {"kind": kind, "uri": _absolute_uri(given or "mlruns"), "run_id": None,
                "project": os.environ.get("MLFLOW_EXPERIMENT_NAME") or DEFAULT_PROJECT}  # fmt: skip
    return {
        "kind": kind,
        # W&B's own folder, wandb/, under the working folder (W&B's default) or the one given:
        # not inside the run folder, whose files never link outside it (W&B's logs are links)
        "uri": str((Path.cwd() if uri is None else Path(uri)).resolve()),
        "run_id": secrets.token_hex(4),  # W&B run ids are ours to choose: known before it starts
        "project": os.environ.get("WANDB_PROJECT") or DEFAULT_PROJECT,
    }


def _absolute_uri(uri: str) -> str:
    """A plain path (``mlruns``) as an absolute ``file:`` URI; any other URI as it is."""
    if "://" in uri or uri.startswith("file:"):
        return uri
    return Path(uri).resolve().as_uri()


def _import(kind: str) -> Any:
    try:
        if kind == "wandb":
            import wandb

            return wandb
        import mlflow

        return mlflow
    except ImportError:
        raise M2TD3Error(
            f"--track {kind} needs {kind} installed: pip install 'm2td3[{EXTRAS[kind]}]'"
        ) from None


def wandb_mode() -> str:
    """``online`` only when this machine is logged in to W&B and ``WANDB_MODE`` allows it."""
    mode = os.environ.get("WANDB_MODE", "").strip().lower()
    if mode in ("offline", "disabled", "online"):
        return mode if mode != "online" or _wandb_logged_in() else "offline"
    return "online" if _wandb_logged_in() else "offline"


def _wandb_logged_in() -> bool:
    if os.environ.get("WANDB_API_KEY"):
        return True
    netrc = Path(os.environ.get("NETRC", Path.home() / ".netrc"))
    try:
        return "api.wandb.ai" in netrc.read_text(errors="replace")
    except OSError:
        return False


class Tracker:
    """One open tracked run; ``log`` takes flat scalars ``{"train/critic_loss": 0.3, …}``."""

    kind = ""

    def log(self, step: int, scalars: Mapping[str, float]) -> None:
        raise NotImplementedError

    def checkpoint(self, name: str, sha256: str) -> None:
        raise NotImplementedError

    def close(self, finished: bool) -> None:
        raise NotImplementedError


class WandbTracker(Tracker):
    kind = "wandb"

    def __init__(self, root: Path, settings: Mapping[str, Any], config: Mapping[str, Any] | None,
                 tags: Sequence[str]) -> None:  # fmt: skip
        wandb = _import("wandb")
        folder = Path(settings.get("uri") or Path.cwd())
        folder.mkdir(parents=True, exist_ok=True)
        self.run = wandb.init(
            project=settings.get("project") or DEFAULT_PROJECT,
            id=settings["run_id"],
            name=Path(root).name,
            resume="allow",
            dir=str(folder),
            mode=wandb_mode(),
            config=dict(config) if config is not None else None,
            tags=list(tags),
            reinit="create_new",  # several seeds' runs open in one process
            settings=wandb.Settings(
                console="off", silent=True, x_disable_stats=True, save_code=False
            ),
        )
        if tags:
            self.run.tags = tuple(dict.fromkeys([*self.run.tags, *tags]))

    def log(self, step: int, scalars: Mapping[str, float]) -> None:
        self.run.log(dict(scalars), step=int(step))

    def checkpoint(self, name: str, sha256: str) -> None:
        self.run.summary[f"checkpoint_sha256/{name}"] = sha256

    def close(self, finished: bool) -> None:
        self.run.finish(exit_code=0 if finished else 1)


class MlflowTracker(Tracker):
    kind = "mlflow"

    def __init__(self, root: Path, settings: Mapping[str, Any], config: Mapping[str, Any] | None,
                 tags: Sequence[str], status: str | None) -> None:  # fmt: skip
        uri = settings["uri"]
        if uri.startswith("file:"):  # MLflow 3 asks for this opt-in to keep using a file store
            os.environ.setdefault("MLFLOW_ALLOW_FILE_STORE", "true")
        from mlflow.tracking import MlflowClient

        _import("mlflow")
        self.client = client = MlflowClient(tracking_uri=uri)
        run_id = settings.get("run_id")
        if run_id is None:
            name = settings.get("project") or DEFAULT_PROJECT
            found = client.get_experiment_by_name(name)
            experiment = found.experiment_id if found else client.create_experiment(name)
            run_id = client.create_run(experiment, run_name=Path(root).name).info.run_id
        elif status is not None:
            client.update_run(run_id, status=status)
        self.run_id: str = run_id
        if config is not None:
            from mlflow.entities import Param

            params = [Param(k, str(v)[:6000]) for k, v in _flat(config).items()]
            existing = client.get_run(self.run_id).data.params
            params = [p for p in params if p.key not in existing]  # params are written once
            for start in range(0, len(params), 100):  # MLflow's batch limit
                client.log_batch(self.run_id, params=params[start : start + 100])
        for tag in tags:
            client.set_tag(self.run_id, tag, "true")
        client.set_tag(self.run_id, "m2td3.run_dir", str(Path(root).resolve()))

    def log(self, step: int, scalars: Mapping[str, float]) -> None:
        import time

        from mlflow.entities import Metric

        now = int(time.time() * 1000)
        metrics = [Metric(k, float(v), now, int(step)) for k, v in scalars.items()]
        for start in range(0, len(metrics), 1000):
            self.client.log_batch(self.run_id, metrics=metrics[start : start + 1000])

    def checkpoint(self, name: str, sha256: str) -> None:
        self.client.set_tag(self.run_id, f"checkpoint_sha256/{name}", sha256)

    def close(self, finished: bool) -> None:
        self.client.set_terminated(self.run_id, "FINISHED" if finished else "KILLED")


def _flat(config: Mapping[str, Any], prefix: str = "") -> dict[str, Any]:
    out: dict[str, Any] = {}
    for key, value in config.items():
        if isinstance(value, Mapping):
            out |= _flat(value, f"{prefix}{key}/")
        else:
            out[f"{prefix}{key}"] = ",".join(map(str, value)) if isinstance(value, list) else value
    return out


def open_tracker(
    root: Path,
    settings: Mapping[str, Any],
    *,
    config: Mapping[str, Any] | None = None,
    tags: Sequence[str] = (),
    training: bool = False,
) -> Tracker:
    """The tracked run ``settings`` name (a new one when it has no id yet: MLflow's is then in
    ``tracker.run_id``). ``training``: this process trains the run (MLflow's status RUNNING)."""
    if settings["kind"] == "wandb":
        return WandbTracker(root, settings, config, tags)
    return MlflowTracker(root, settings, config, tags, "RUNNING" if training else None)


class SafeTracker:
    """A tracker whose failure is one line on stderr, after which it is dropped: the run's own
    files hold every record, and a training never stops for its tracker."""

    def __init__(self, tracker: Tracker | None):
        self.tracker = tracker

    def _call(self, what: str, *args: Any) -> None:
        if self.tracker is None:
            return
        try:
            getattr(self.tracker, what)(*args)
        except Exception as error:
            kind, self.tracker = self.tracker.kind, None
            print(
                f"--track {kind}: {what} failed ({type(error).__name__}: {error}); the run "
                "goes on untracked (metrics.jsonl holds every record)",
                file=sys.stderr,
            )

    def log(self, step: int, scalars: Mapping[str, float]) -> None:
        self._call("log", step, scalars)

    def checkpoint(self, name: str, sha256: str) -> None:
        self._call("checkpoint", name, sha256)

    def close(self, finished: bool) -> None:
        self._call("close", finished)
        self.tracker = None


def evaluation_scalars(record: Mapping[str, Any], omega_names: Sequence[str]) -> dict[str, float]:
    """An ``eval`` record of ``metrics.jsonl`` as the tracker's scalars (``eval/R_worst``,
    ``eval/worst_omega/torso_mass``, …)."""
    kind = record["kind"]
    scalars = {f"{kind}/{s.log_key}": float(record[s.log_key]) for s in STATISTICS}
    omega = record.get("worst_omega") or []
    for index, value in enumerate(omega):
        name = omega_names[index] if len(omega_names) == len(omega) else str(index)
        scalars[f"{kind}/worst_omega/{name}"] = float(value)
    return scalars


def track_evaluation(root: Path, records: Sequence[Mapping[str, Any]],
                     omega_names: Sequence[str]) -> None:  # fmt: skip
    """Send the ``eval`` records an evaluation has just appended to the run's tracked run (when
    the run is tracked); a failure is one line, never the evaluation's error."""
    from m2td3.run_folder.provenance import read_provenance

    try:
        settings = read_provenance(root).get("tracking")
    except M2TD3Error:
        return
    if not records or not settings or settings.get("run_id") is None:
        return
    try:
        tracker = open_tracker(root, settings)
    except Exception as error:
        print(f"--track {settings.get('kind')}: the evaluation was not sent ({error})",
              file=sys.stderr)  # fmt: skip
        return
    safe = SafeTracker(tracker)
    for record in sorted(records, key=lambda r: r["step"]):
        safe.log(record["step"], evaluation_scalars(record, omega_names))
    if safe.tracker is not None:
        try:
            if isinstance(tracker, WandbTracker):
                tracker.run.finish()  # this process's share of the run; no exit status
        except Exception:
            pass
