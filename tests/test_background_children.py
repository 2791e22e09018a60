"""A training killed while its background evaluation runs takes the evaluation with it
(issue 34, cases 3 and 4): ``kill -TERM`` and ``kill -9`` of ``train --evaluate-every`` leave no
evaluation job (``m2td3.workflows.jobs`` with an evaluate spec) behind, holding the evaluation
folder's lock."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from m2td3.run_folder import RunFolder
from m2td3.run_folder.lock import is_locked

pytestmark = pytest.mark.skipif(not Path("/proc").is_dir(), reason="reads /proc")


def evaluators_of(run_dir: Path) -> list[int]:
    """The pids of the evaluation jobs working on ``run_dir`` (their spec, their argument,
    names the kind and the run folder)."""
    found = []
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            words = (entry / "cmdline").read_bytes().split(b"\0")
            state = (entry / "stat").read_text().split()[2]
        except OSError:
            continue
        if state != "Z" and b"m2td3.workflows.jobs" in words and _evaluates(words, run_dir):
            found.append(int(entry.name))
    return found


def _evaluates(words: list[bytes], run_dir: Path) -> bool:
    for word in words:
        try:
            spec = json.loads(word)
        except ValueError:
            continue
        if isinstance(spec, dict) and spec.get("kind") == "evaluate":
            return spec.get("run_dir") == str(run_dir)
    return False


def wait_for(condition, seconds: float) -> bool:
    deadline = time.monotonic() + seconds
    while time.monotonic() < deadline:
        if condition():
            return True
        time.sleep(0.1)
    return condition()


@pytest.mark.long
@pytest.mark.parametrize("how", [signal.SIGTERM, signal.SIGKILL])
def test_killing_the_training_kills_its_background_evaluation(how, tmp_path):
    run_dir = tmp_path / "run"
    command = [
        sys.executable, "-m", "m2td3.cli", "train", "--scenario", "Hopper-2", "--steps", "4000",
        "--checkpoint-interval", "200", "--evaluate-every", "200", "--eval-points", "10",
        "--eval-episodes", "30", "--set", "start_steps=100", "--set", "hidden=8,8",
        "--set", "batch_size=16", "--run-dir", str(run_dir), "--no-progress",
    ]  # fmt: skip
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    training = subprocess.Popen(command, env=env, stdout=subprocess.DEVNULL,
                                stderr=subprocess.DEVNULL)  # fmt: skip
    try:
        assert wait_for(lambda: evaluators_of(run_dir), 120), "no background evaluation started"
        training.send_signal(how)
        training.wait(30)
        assert wait_for(lambda: not evaluators_of(run_dir), 10), evaluators_of(run_dir)
        assert not is_locked(RunFolder(run_dir).evaluation_lock)
    finally:
        training.kill()
        for pid in evaluators_of(run_dir):
            os.kill(pid, signal.SIGKILL)
