"""Issue 43, cases 7, 9, 14, 15, 16 and 18: each reproduced as the probe wrote it."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from helpers import run_cli

from m2td3.errors import M2TD3Error
from m2td3.run_folder import RunFolder, write_json


# -- case 7: an earlier version's demo marker lists no files: the folder is not the demo's --------
def test_a_demo_marker_without_a_file_list_keeps_the_users_files(tmp_path, capsys, monkeypatch):
    folder = tmp_path / "D"
    run = RunFolder(folder)
    write_json(run.config, {"version": 1})
    write_json(run.summary, {"steps": 10, "episodes": 1})
    (folder / "report").mkdir()
    (folder / "report" / "table.md").write_text("| the demo's |")
    (folder / "evaluation" / "mine").mkdir(parents=True)
    # an earlier version's demo.json: the folder it was made in, no list of the files it wrote
    write_json(run.demo_marker, {"created_by": "m2td3 demo", "run_dir": str(folder.resolve())})
    (folder / "report" / "notes.md").write_text("mine")
    (folder / "evaluation" / "mine" / "analysis.txt").write_text("mine too")

    def no_training(*args, **kwargs):
        raise AssertionError("the demo trained into a folder it refused")

    monkeypatch.setattr("m2td3.workflows.demo.train", no_training)
    code, _, err = run_cli(["demo", "--run-dir", str(folder)], capsys, monkeypatch)
    assert code == 2 and err.count("\n") == 1, err
    assert "refusing to replace" in err and "does not list the files" in err
    assert (folder / "report" / "notes.md").read_text() == "mine"
    assert (folder / "evaluation" / "mine" / "analysis.txt").read_text() == "mine too"
