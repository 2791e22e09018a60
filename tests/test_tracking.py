"""``--track mlflow|wandb`` (issue 41, item 2) with the real libraries: a run trained, stopped,
resumed, then evaluated from another process reports every training and evaluation metric to one
tracked run, read back with MLflow's own client (a file store) and from W&B's offline run files;
the config, the tags and the checkpoints' SHA-256 go there too."""

from __future__ import annotations

import glob
import json
import struct
import subprocess
import sys
from pathlib import Path

import pytest

import m2td3
from m2td3.errors import M2TD3Error
from m2td3.run_folder import RunFolder, read_metrics
from m2td3.run_folder.provenance import read_provenance
from m2td3.run_folder.tracking import check_tracking

SMALL = {"hidden": (8, 8), "start_steps": 50, "batch_size": 16, "n_candidates": 2}


def stop_at_first_checkpoint(snapshot):
    return "stop" if snapshot.event == "checkpoint" else None


def train_resume_and_evaluate_elsewhere(run_dir: Path, **track) -> m2td3.Run:
    run = m2td3.train("InvertedPendulum-1", "m2td3", steps=300, seed=0, run_dir=run_dir,
                      checkpoint_interval=100, log_interval=100, tags=["tracked"],
                      callbacks=[stop_at_first_checkpoint], **track, **SMALL)  # fmt: skip
    assert not run.finished
    run.resume()  # the same tracked run
    assert run.finished
    evaluated = subprocess.run(  # another process: its points go to the same tracked run
        [sys.executable, "-m", "m2td3.cli", "evaluate", str(run_dir), "--checkpoints", "all",
         "--points", "2", "--episodes", "1", "--workers", "1", "--no-progress"],
        capture_output=True, text=True, timeout=600, check=False,
    )  # fmt: skip
    assert evaluated.returncode == 0, evaluated.stderr
    return run


def expected_series(run: m2td3.Run) -> dict[str, list[tuple[int, float]]]:
    """Every scalar of metrics.jsonl as the tracker names it: (step, value) in log order."""
    from m2td3.run_folder import RunLogger
    from m2td3.run_folder.logs import _config, _omega_names

    logger = RunLogger.__new__(RunLogger)  # only its naming of scalars (no files opened)
    logger.omega_names = _omega_names(_config(run.folder))
    series: dict[str, list[tuple[int, float]]] = {}
    for record in read_metrics(run.folder):
        kind, step = record["kind"], record["step"]
        if kind == "eval":
            values = {f"eval/{k}": record[k] for k in ("R_worst", "R_average", "R_ref")}
            for name, value in zip(logger.omega_names, record["worst_omega"]):
                values[f"eval/worst_omega/{name}"] = value
        else:
            fields = {k: v for k, v in record.items() if k not in ("kind", "step")}
            values = logger.scalars(kind, fields)
        for name, value in values.items():
            series.setdefault(name, []).append((step, float(value)))
    return series


@pytest.mark.long
def test_mlflow_file_store_holds_every_metric_of_training_resume_and_evaluation(
    tmp_path, monkeypatch
):
    pytest.importorskip("mlflow")
    from mlflow.tracking import MlflowClient

    monkeypatch.chdir(tmp_path)  # the default store: mlruns/ in the working folder
    run = train_resume_and_evaluate_elsewhere(tmp_path / "run", track="mlflow")
    tracking = read_provenance(run.path)["tracking"]
    assert tracking["uri"] == (tmp_path / "mlruns").resolve().as_uri()
    client = MlflowClient(tracking_uri=tracking["uri"])
    experiment = client.get_experiment_by_name("m2td3")
    [tracked] = client.search_runs([experiment.experiment_id])  # one run: resume continued it
    assert tracked.info.run_id == tracking["run_id"]
    assert tracked.info.status == "FINISHED"
    series = expected_series(run)
    assert "train/candidate_omega/1/pole_mass" in series  # ω̂_2 and p_2 are there
    assert "train/candidate_prob/1" in series
    assert sorted(s for s, _ in series["eval/R_worst"]) == [100, 200, 300]
    for name, points in series.items():
        history = client.get_metric_history(tracked.info.run_id, name)
        assert sorted((m.step, m.value) for m in history) == sorted(points), name
    data = client.get_run(tracked.info.run_id).data
    assert data.tags["tracked"] == "true"
    assert data.params["hyperparameters/hidden"] == "8,8"
    assert data.params["algorithm"] == "m2td3"
    manifest = run.folder.manifest()
    for step in (100, 200, 300):
        key = run.folder.key(run.folder.policy(step))
        assert data.tags[f"checkpoint_sha256/{key}"] == manifest[key]


def wandb_records(path: str):
    """The protobuf records of a W&B run file (LevelDB's log format after a 7-byte header)."""
    data = Path(path).read_bytes()
    assert data[:4] == b":W&B"
    pos, block, pending = 7, 32768, b""
    while pos + 7 <= len(data):
        left = block - pos % block
        if left < 7:  # a block's tail too short for a header is padding
            pos += left
            continue
        _crc, length, kind = struct.unpack("<IHB", data[pos : pos + 7])
        if kind == 0 and length == 0:
            pos += left
            continue
        chunk, pos = data[pos + 7 : pos + 7 + length], pos + 7 + length
        if kind == 1:  # full
            yield chunk
        elif kind == 2:  # first
            pending = chunk
        elif kind == 3:  # middle
            pending += chunk
        elif kind == 4:  # last
            yield pending + chunk
            pending = b""


@pytest.mark.long
def test_wandb_offline_files_hold_every_metric_of_training_resume_and_evaluation(
    tmp_path, monkeypatch
):
    pytest.importorskip("wandb")
    from wandb.proto import wandb_internal_pb2

    for name, value in {"WANDB_MODE": "offline", "WANDB_SILENT": "true",
                        "WANDB_ERROR_REPORTING": "false"}.items():  # fmt: skip
        monkeypatch.setenv(name, value)
    monkeypatch.delenv("WANDB_API_KEY", raising=False)
    monkeypatch.chdir(tmp_path)  # W&B's files go to wandb/ in the working folder
    run = train_resume_and_evaluate_elsewhere(tmp_path / "run", track="wandb")
    tracking = read_provenance(run.path)["tracking"]
    assert tracking["uri"] == str(tmp_path.resolve())
    files = sorted(glob.glob(str(tmp_path / "wandb" / "offline-run-*" / "run-*.wandb")))
    assert len(files) == 3  # training, its resume, the other process's evaluation
    assert all(Path(f).name == f"run-{tracking['run_id']}.wandb" for f in files)  # one run id
    found: dict[str, list[tuple[int, float]]] = {}
    tags, config, summary = set(), {}, {}
    for path in files:
        for raw in wandb_records(path):
            record = wandb_internal_pb2.Record()
            record.ParseFromString(raw)
            kind = record.WhichOneof("record_type")
            if kind == "history":
                row = {i.key or "/".join(i.nested_key): json.loads(i.value_json)
                       for i in record.history.item}  # fmt: skip
                for name, value in row.items():
                    if not name.startswith("_"):
                        found.setdefault(name, []).append((row["_step"], float(value)))
            elif kind == "run":
                tags |= set(record.run.tags)
                config |= {u.key: json.loads(u.value_json) for u in record.run.config.update}
            elif kind == "summary":
                summary |= {u.key: json.loads(u.value_json) for u in record.summary.update if u.key}
    series = expected_series(run)
    assert sorted(s for s, _ in series["eval/R_worst"]) == [100, 200, 300]
    assert set(found) == set(series)
    for name, points in series.items():
        assert sorted(found[name]) == sorted(points), name
    assert "tracked" in tags
    assert config["algorithm"] == "m2td3" and config["hyperparameters"]["hidden"] == [8, 8]
    manifest = RunFolder(run.path).manifest()
    key = run.folder.key(run.folder.policy(300))
    assert summary[f"checkpoint_sha256/{key}"] == manifest[key]


def test_tracking_settings_are_checked_before_any_folder(tmp_path):
    with pytest.raises(M2TD3Error, match="track takes wandb or mlflow"):
        m2td3.train("InvertedPendulum-1", "td3", steps=100, run_dir=tmp_path / "r", track="tb")
    assert not (tmp_path / "r").exists()
    with pytest.raises(M2TD3Error, match="a tracking URI is for --track"):
        check_tracking(None, "mlruns")


@pytest.mark.long
def test_rarl_trpo_reports_to_its_tracked_run_like_the_off_policy_learners(tmp_path, monkeypatch):
    """The on-policy loop (RARL-TRPO) feeds the tracker the same records: every scalar of its
    metrics.jsonl, the config, and both checkpoints' SHA-256 (protagonist and adversary)."""
    pytest.importorskip("mlflow")
    from mlflow.tracking import MlflowClient

    monkeypatch.chdir(tmp_path)
    run = m2td3.train("InvertedPendulum-1", "rarl-trpo", steps=800, run_dir=tmp_path / "run",
                      checkpoint_interval=400, track="mlflow", hidden=(8, 8),
                      trpo_batch_steps=400)  # fmt: skip
    assert run.finished
    tracking = read_provenance(run.path)["tracking"]
    client = MlflowClient(tracking_uri=tracking["uri"])
    tracked = client.get_run(tracking["run_id"])
    assert tracked.info.status == "FINISHED"
    series = expected_series(run)
    assert "train/kl" in series
    for name, points in series.items():
        history = client.get_metric_history(tracked.info.run_id, name)
        assert sorted((m.step, m.value) for m in history) == sorted(points), name
    assert tracked.data.params["algorithm"] == "rarl-trpo"
    manifest = run.folder.manifest()
    assert len(run.checkpoints) == 2  # at the first iteration past each interval (401, 800)
    for step in run.checkpoints:
        for path in (run.folder.policy(step), run.folder.adversary(step)):
            key = run.folder.key(path)
            assert tracked.data.tags[f"checkpoint_sha256/{key}"] == manifest[key]
