"""Issue 34, the run folder's cases: external folders named per label (1), `|` in a Markdown
table (7), a failed re-evaluation that keeps the record and the results together (8), integer
settings never truncated (9, 15), unreadable and deep folders found or named in one line (19,
20, 21), default run folders that never collide (29).

``TR`` and ``EX`` are the issue's: a 400-step InvertedPendulum-1 training and a 3-point,
2-episode evaluation. Tests run as root, which ignores permissions, so an unsearchable folder is
simulated (os.stat, os.listdir and os.access answer as they would for a user); one test drops
to ``nobody`` in a subprocess to check the simulation against the kernel."""

from __future__ import annotations

import contextlib
import errno
import json
import os
import re
import shutil
import subprocess
import sys
import tempfile
import textwrap
from collections.abc import Iterator
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
from helpers import fake_evaluated_run, run_cli, tiny_config

import m2td3
from m2td3.errors import M2TD3Error, describe_os_error
from m2td3.evaluation.external import default_output, folder_label
from m2td3.reporting import robust_stats
from m2td3.reporting.tables import find_runs, markdown_cell, markdown_table
from m2td3.run_folder import RunFolder, TrainConfig, default_run_dir, layout, run_folders
from m2td3.run_folder.summary import EvaluationSummary

IP = "InvertedPendulum-1"
TR = ["train", "--scenario", IP, "--seed", "1", "--steps", "400", "--set", "start_steps=100",
      "--set", "hidden=32,32", "--set", "batch_size=32", "--checkpoint-interval", "200",
      "--no-progress"]  # fmt: skip
EX = ["--scenario", IP, "--points", "3", "--episodes", "2", "--workers", "1"]

POLICY = """
import numpy as np

def act(obs):
    return np.clip(0.5 * obs[:, 1:2], -3.0, 3.0)
"""
#: The same file and attribute (so the same policy to `--out`), now failing on the grid's
#: observations while passing the dummy batch of zeros checked before any work.
FAILING = """
import numpy as np

def act(obs):
    if np.any(obs != 0):
        raise RuntimeError("this policy broke during the grid")
    return np.zeros((len(obs), 1))  # a longer file than before: no stale bytecode
"""


def one_line(code: int, err: str, *needles: str) -> None:
    assert code == 2, err
    assert err.startswith("error: ") and err.strip().count("\n") == 0, err
    assert "Traceback" not in err, err
    for needle in needles:
        assert needle in err, err


def evaluate_external(policy: str, capsys, monkeypatch, *extra: str) -> tuple[int, str, str]:
    return run_cli(["evaluate", "--policy", policy, *EX, "--no-progress", *extra], capsys,
                   monkeypatch)  # fmt: skip


def table_rows(markdown: str) -> list[list[str]]:
    """Cells of each table row, split at the `|` a Markdown renderer splits at: not after a
    backslash escape (``\\|``, and ``\\\\`` is one escaped backslash)."""
    rows = []
    for line in markdown.splitlines():
        if not line.startswith("|"):
            continue
        cells, current, i = [], "", 1
        while i < len(line):
            if line[i] == "\\" and i + 1 < len(line):
                current += line[i : i + 2]
                i += 2
                continue
            if line[i] == "|":
                cells.append(current.strip())
                current = ""
            else:
                current += line[i]
            i += 1
        rows.append(cells)
    return rows


# -- 1: two labels never share an external folder ------------------------------------------------
@pytest.mark.filterwarnings("ignore:Glyph .* missing from font")  # CJK labels in the figures
def test_labels_differing_only_in_non_ascii_characters_keep_folders_of_their_own(
    tmp_path, capsys, monkeypatch
):
    monkeypatch.chdir(tmp_path)
    Path("policy.py").write_text(POLICY)
    folders = []
    for label in ("政策A", "模型A"):
        code, out, err = evaluate_external("policy.py:act", capsys, monkeypatch, "--label", label)
        assert code == 0, err
        folders.append(re.search(r"results: (\S+)", out).group(1))
    assert folders[0] != folders[1]
    for folder, label in zip(folders, ("政策A", "模型A"), strict=True):
        run = RunFolder(Path(folder))
        assert json.loads(run.external.read_text())["label"] == label
        assert EvaluationSummary.read(run.evaluation_summary).algorithm == label
    code, out, err = run_cli(["report", "runs", "--out", "report"], capsys, monkeypatch)
    assert code == 0, err
    labels = {row[1] for row in table_rows(Path("report/table.md").read_text())[2:]}
    assert {label.split(",")[0] for label in labels} == {"政策A", "模型A"}


def test_a_folder_label_is_distinct_for_distinct_labels_and_unchanged_when_safe():
    assert folder_label("sb3-td3") == "sb3-td3"  # plain labels keep the folders they had
    assert folder_label("政策A") == "政策A"  # letters of any script are kept
    assert folder_label("sb3|td3") != folder_label("sb3/td3") != folder_label("sb3_td3")
    assert re.fullmatch(r"sb3_td3-[0-9a-f]{8}", folder_label("sb3|td3"))
    long = folder_label("政" * 200)  # 600 bytes: cut, and kept apart from its neighbours
    assert len(long.encode()) < 120 and long != folder_label("政" * 199)
    spec = "policy.py:act"
    names = {default_output(spec, IP, label, "0" * 64).name for label in ("a b", "a_b", "a/b")}
    assert len(names) == 3


def test_a_default_folder_holding_another_label_is_never_replaced(tmp_path, capsys, monkeypatch):
    """Two labels a case-insensitive file system reads as one folder name (simulated): the
    second is refused in one line, the first one's results stay."""
    import m2td3.evaluation.external as external

    monkeypatch.chdir(tmp_path)
    monkeypatch.setattr(external, "folder_label", lambda text: text.lower())
    Path("policy.py").write_text(POLICY)
    code, out, err = evaluate_external("policy.py:act", capsys, monkeypatch, "--label", "SB3")
    assert code == 0, err
    folder = RunFolder(Path(re.search(r"results: (\S+)", out).group(1)))
    before = folder.evaluation_summary.read_bytes()
    code, _, err = evaluate_external("policy.py:act", capsys, monkeypatch, "--label", "sb3")
    one_line(code, err, "holds the results of --label 'SB3'", "--overwrite")
    assert folder.evaluation_summary.read_bytes() == before
    assert json.loads(folder.external.read_text())["label"] == "SB3"


# -- 7: a `|` in a label stays inside its cell ----------------------------------------------------
def test_a_label_with_a_pipe_keeps_every_number_in_its_column(tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    Path("policy.py").write_text(POLICY)
    code, _, err = evaluate_external("policy.py:act", capsys, monkeypatch, "--label", "sb3|td3")
    assert code == 0, err
    code, _, err = run_cli(["report", "runs", "--out", "report"], capsys, monkeypatch)
    assert code == 0, err
    header, rule, row = table_rows(Path("report/table.md").read_text())
    assert len(row) == len(header) == len(rule)
    assert row[0] == IP and row[1].startswith("sb3\\|td3") and row[2] == "1"
    assert all(re.fullmatch(r"-?\d+\.\d", value) for value in row[3:])


def test_markdown_cells_escape_pipes_backslashes_and_line_breaks():
    assert markdown_cell("sb3|td3") == "sb3\\|td3"
    assert markdown_cell("a\\|b") == "a\\\\\\|b"  # the backslash stays text, the pipe too
    assert markdown_cell("two\nlines") == "two lines"
    rows = [{"scenario": IP, "algorithm": "a\\|b|c", "seeds": 2}]
    for metric in ("worst", "average", "reference"):
        rows[0] |= {metric: 1.0, f"{metric}_se": 0.5}
    header, _, row = table_rows(markdown_table(rows))
    assert len(row) == len(header)


def test_stats_markdown_escapes_a_pipe_in_an_algorithm_label():
    scores = {"sb3|td3": np.array([[1.0], [2.0], [3.0]]), "m2td3": np.array([[2.0], [3.0], [4.0]])}
    stats = robust_stats.robust_statistics(scores, [IP], reps=robust_stats.MIN_REPS)
    tables = robust_stats.markdown_table(stats).split("\n\n")
    for table in tables:
        rows = table_rows(table)
        assert all(len(row) == len(rows[0]) for row in rows), table


# -- 8: a failed re-evaluation changes nothing -----------------------------------------------------
def test_a_failed_re_evaluation_under_a_new_label_keeps_record_and_results_together(
    tmp_path, capsys, monkeypatch
):
    monkeypatch.chdir(tmp_path)
    Path("policy.py").write_text(POLICY)
    code, _, err = evaluate_external("policy.py:act", capsys, monkeypatch, "--label", "old",
                                     "--out", "out")  # fmt: skip
    assert code == 0, err
    run = RunFolder(Path("out"))
    record, summary = run.external.read_bytes(), run.evaluation_summary.read_bytes()
    grid = run.grid(0).with_suffix(".npz").read_bytes()
    Path("policy.py").write_text(FAILING)
    code, _, err = evaluate_external("policy.py:act", capsys, monkeypatch, "--label", "new",
                                     "--out", "out")  # fmt: skip
    one_line(code, err, "this policy broke during the grid")
    assert run.external.read_bytes() == record  # label "old", the old hash
    assert run.evaluation_summary.read_bytes() == summary
    assert run.grid(0).with_suffix(".npz").read_bytes() == grid
    code, _, err = run_cli(["report", "out", "--out", "report"], capsys, monkeypatch)
    assert code == 0, err
    (row,) = table_rows(Path("report/table.md").read_text())[2:]
    old = EvaluationSummary.read(run.evaluation_summary).last
    assert row[1].startswith("old,") and row[3] == f"{old.worst:.1f}"
    # a re-evaluation that succeeds changes the label, the hash and the numbers together
    Path("policy.py").write_text(POLICY.replace("0.5 *", "0.25 *"))
    code, _, err = evaluate_external("policy.py:act", capsys, monkeypatch, "--label", "new",
                                     "--out", "out")  # fmt: skip
    assert code == 0, err
    recorded = json.loads(run.external.read_text())
    new = EvaluationSummary.read(run.evaluation_summary)
    assert recorded["label"] == new.algorithm == "new"
    assert recorded["policy_sha256"] == new.last.policy_sha256 != old.policy_sha256


# -- 9, 15: integer settings are integers -----------------------------------------------------
@pytest.mark.parametrize(
    ("given", "field"),
    [
        ({"steps": 1500.7}, "steps"),
        ({"seed": 0.9}, "seed"),
        ({"steps": 1500, "seed": 0.9}, "seed"),
        ({"steps": float("nan")}, "steps"),
        ({"steps": float("inf")}, "steps"),
        ({"steps": 1500, "seed": float("nan")}, "seed"),
        ({"steps": True}, "steps"),
        ({"steps": 1500, "seed": False}, "seed"),
        ({"steps": 1500, "checkpoint_interval": 100.5}, "checkpoint_interval"),
        ({"steps": 1500, "state_interval": "100"}, "state_interval"),
        ({"steps": 1500, "log_interval": 1e2}, "log_interval"),
    ],
)
def test_a_non_integer_setting_is_refused_in_one_line_naming_it(given, field):
    with pytest.raises(M2TD3Error) as refused:
        TrainConfig.create(IP, "m2td3", **given)
    message = str(refused.value)
    assert message.startswith(f"{field} must be an integer from ") and "\n" not in message
    assert repr(given[field]) in message


def test_the_python_api_refuses_what_truncation_would_hide(tmp_path):
    for given in ({"steps": 1500.7, "seed": 0.9}, {"steps": float("nan")},
                  {"steps": float("inf")}, {"steps": 1500, "seed": float("nan")}):  # fmt: skip
        with pytest.raises(M2TD3Error, match=r"^(steps|seed) must be an integer"):
            m2td3.train(IP, run_dir=tmp_path / "run", **given)
    assert not (tmp_path / "run").exists()
    config = TrainConfig.create(IP, seed=np.int64(3), steps=np.int32(1500))  # NumPy integers
    assert (config.seed, config.steps) == (3, 1500) and type(config.steps) is int
    with pytest.raises(M2TD3Error, match=r"^seed must be an integer"):
        TrainConfig(
            IP, seed=0.9, steps=1500, checkpoint_interval=100, state_interval=100
        ).validate()


# -- 19, 20: an unreadable folder is one line, or one note -----------------------------------------
@contextlib.contextmanager
def unsearchable(folder: Path) -> Iterator[None]:
    """``folder`` as a user sees it after ``chmod 000``: it can be seen (stat) but neither
    listed nor entered (EACCES), and os.access says so."""
    locked = os.path.abspath(folder)
    real_stat, real_lstat, real_listdir, real_scandir, real_access = (
        os.stat, os.lstat, os.listdir, os.scandir, os.access,
    )  # fmt: skip

    def inside(path, strictly: bool) -> bool:
        if isinstance(path, int):
            return False
        path = os.path.abspath(os.fsdecode(path))
        return path.startswith(locked + os.sep) or (not strictly and path == locked)

    def denied(path):
        return PermissionError(errno.EACCES, os.strerror(errno.EACCES), os.fsdecode(path))

    def stat(path, *args, **kwargs):
        if inside(path, strictly=True):
            raise denied(path)
        return real_stat(path, *args, **kwargs)

    def lstat(path, *args, **kwargs):
        if inside(path, strictly=True):
            raise denied(path)
        return real_lstat(path, *args, **kwargs)

    def listdir(path=".", *args, **kwargs):
        if inside(path, strictly=False):
            raise denied(path)
        return real_listdir(path, *args, **kwargs)

    def scandir(path=".", *args, **kwargs):
        if inside(path, strictly=False):
            raise denied(path)
        return real_scandir(path, *args, **kwargs)

    def access(path, mode, *args, **kwargs):
        if inside(path, strictly=True) or (inside(path, strictly=False) and mode != os.F_OK):
            return False
        return real_access(path, mode, *args, **kwargs)

    with pytest.MonkeyPatch.context() as patch:
        for name, fake in (("stat", stat), ("lstat", lstat), ("listdir", listdir),
                           ("scandir", scandir), ("access", access)):  # fmt: skip
            patch.setattr(os, name, fake)
        yield


def test_report_beside_an_unreadable_folder_names_it_and_reports_the_rest(
    tmp_path, capsys, monkeypatch
):
    monkeypatch.chdir(tmp_path)
    fake_evaluated_run(Path("runs"), "ok", tiny_config(steps=900), 5.0)
    fake_evaluated_run(Path("runs/locked"), "hidden", tiny_config(steps=900, seed=4), 7.0)
    with unsearchable(Path("runs/locked")):
        code, out, err = run_cli(["report", "runs", "--out", "report"], capsys, monkeypatch)
        assert code == 0, err
        assert "Traceback" not in err + out
        assert "left out runs/locked: cannot read this folder (Permission denied)" in out
        ((_, _, seeds, *_),) = table_rows(Path("report/table.md").read_text())[2:]
        assert seeds == "1"
        # nothing else to report: one line, saying why (the CLI's own check of the paths it
        # is given refuses an unreadable one before; the library says it the same way)
        with pytest.raises(M2TD3Error) as refused:
            find_runs([Path("runs/locked")])
        assert str(refused.value) == (
            "no evaluated run under runs/locked can be reported: runs/locked: cannot read this "
            "folder (Permission denied): runs inside it are not reported"
        )
        # discovery without a list of notes (what `m2td3 evaluate runs` uses) names the folder
        with pytest.raises(M2TD3Error, match=r"^cannot read the folder runs/locked \(Perm"):
            run_folders([Path("runs")])


def test_describe_os_error_never_raises_and_names_the_unsearchable_folder(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    Path("locked").mkdir()
    error = PermissionError(errno.EACCES, "Permission denied", "locked/r")
    with unsearchable(Path("locked")):
        assert describe_os_error(error) == (
            "cannot access locked/r: Permission denied (the folder locked cannot be searched: "
            "it lacks execute permission)"
        )
    # whatever probing the file raises (Path.exists, Path.cwd), a line comes back
    monkeypatch.setattr(Path, "exists", lambda self: (_ for _ in ()).throw(PermissionError()))
    message = describe_os_error(PermissionError(errno.EACCES, "Permission denied", "x/y"))
    assert message == "cannot access x/y: Permission denied"
    monkeypatch.setattr(Path, "cwd", lambda: (_ for _ in ()).throw(FileNotFoundError()))
    message = describe_os_error(FileNotFoundError(errno.ENOENT, "No such file", "a"), reading=True)
    assert message == "cannot access a: No such file"


def test_train_into_an_unsearchable_folder_is_one_line(tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    Path("locked").mkdir()
    with unsearchable(Path("locked")):
        code, _, err = run_cli([*TR, "--run-dir", "locked/r"], capsys, monkeypatch)
    one_line(code, err, "cannot access locked/r: Permission denied", "the folder locked cannot be")
    assert os.listdir("locked") == []


_AS_NOBODY = """
import os, sys
from m2td3.cli import main

def cli(*args):
    sys.argv = ["m2td3", *args]
    try:
        main()
    except SystemExit as exited:
        return exited.code
    return 0

tr = {tr!r}
# first as root, so every module the commands import is loaded (the interpreter's own files
# may be out of nobody's reach); root ignores the permissions, so nothing is refused yet
assert cli("report", "runs", "--out", "warm") == 0
cli(*tr, "--set", "batch_size=100000", "--run-dir", "warm-run")  # refused before training
os.setegid(65534)
os.seteuid(65534)
print("as nobody", file=sys.stderr, flush=True)
cli("report", "runs", "--out", "report")
sys.stdout.flush()
print("--", file=sys.stderr, flush=True)
cli(*tr, "--run-dir", "locked/r")
"""


@pytest.mark.skipif(
    not hasattr(os, "seteuid") or os.geteuid() != 0, reason="drops from root to nobody"
)
def test_unreadable_folders_as_an_unprivileged_user_see_them():
    """The kernel's answer, not a simulation: `chmod 000` folders seen by `nobody`."""
    root = Path(tempfile.mkdtemp(prefix="m2td3-nobody-"))
    try:
        root.chmod(0o777)
        runs = root / "runs"
        fake_evaluated_run(runs, "ok", tiny_config(steps=900), 5.0)
        fake_evaluated_run(runs / "locked", "hidden", tiny_config(steps=900, seed=4), 7.0)
        for folder in (runs, *runs.iterdir()):
            folder.chmod(0o777)
        (root / "locked").mkdir()
        script = textwrap.dedent(_AS_NOBODY).format(tr=TR)
        for folder in (runs / "locked", root / "locked"):
            folder.chmod(0)
        done = subprocess.run(
            [sys.executable, "-c", script], cwd=root, capture_output=True, text=True,
            timeout=300, env={**os.environ, "HOME": str(root)},
        )  # fmt: skip
        err = done.stderr.split("as nobody\n", 1)[-1]
        assert "Traceback" not in err, done.stderr
        report_err, train_err = err.split("--\n")
        assert report_err == "", done.stderr
        assert "left out runs/locked: cannot read this folder (Permission denied)" in done.stdout
        assert train_err.strip() == (
            "error: cannot access locked/r: Permission denied (the folder locked cannot be "
            "searched: it lacks execute permission)"
        ), done.stderr
    finally:
        for folder in (root / "runs" / "locked", root / "locked"):
            if folder.exists():
                folder.chmod(0o755)
        shutil.rmtree(root)


# -- 21: a tree of any depth ---------------------------------------------------------------------
def test_report_beside_a_1100_level_folder_tree(tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    fake_evaluated_run(Path("runs"), "ok", tiny_config(steps=900), 5.0)
    deep = Path("runs/deep")
    levels = [deep]
    for _ in range(1100):
        levels.append(levels[-1] / "d")
    try:
        for level in levels:  # one mkdir at a time: os.makedirs recurses as deep as the tree
            level.mkdir()
        fake_evaluated_run(levels[-1], "bottom", tiny_config(steps=900, seed=4), 7.0)
        code, _, err = run_cli(["report", "runs", "--out", "report"], capsys, monkeypatch)
        assert code == 0, err
        (row,) = table_rows(Path("report/table.md").read_text())[2:]
        assert row[2] == "2"  # the run 1,101 levels down is found as well
        assert [f.root.name for f in run_folders([Path("runs")])] == ["bottom", "ok"]
    finally:  # removed from the bottom up: shutil.rmtree recurses as deep as the tree too
        shutil.rmtree(levels[-1] / "bottom", ignore_errors=True)
        for level in reversed(levels):
            if level.exists():
                level.rmdir()


def test_discovery_keeps_path_order_and_lists_a_linked_folder_once(tmp_path):
    for name in ("b", "a/x", "a/y", "c"):
        fake_evaluated_run(tmp_path / "runs", name, tiny_config(steps=900), 1.0)
    (tmp_path / "runs" / "z").symlink_to(tmp_path / "runs" / "a")
    (tmp_path / "runs" / "a" / "loop").symlink_to(tmp_path / "runs")
    found = [f.root.relative_to(tmp_path / "runs").as_posix() for f in run_folders([tmp_path])]
    assert found == ["a/x", "a/y", "b", "c"]


# -- 29: default folders never collide ----------------------------------------------------------
SHAPE = re.compile(r"runs/InvertedPendulum-1__m2td3__s1__\d{8}-\d{6}-[0-9a-f]{6}")


def one_second(monkeypatch) -> None:
    """Every default folder name is made in the same second (the clock of the naming only)."""
    monkeypatch.setattr(layout, "time", SimpleNamespace(strftime=lambda fmt: "20261214-101500"))


def test_default_run_folders_of_one_second_differ(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    one_second(monkeypatch)
    names = {default_run_dir(IP, "m2td3", 1).as_posix() for _ in range(50)}
    assert len(names) == 50 and all(SHAPE.fullmatch(name) for name in names)


@pytest.mark.long
def test_two_trainings_started_in_one_second_without_run_dir_both_run(
    tmp_path, capsys, monkeypatch
):
    monkeypatch.chdir(tmp_path)
    one_second(monkeypatch)
    short = [*TR[:6], "200", *TR[7:]]  # TR, 200 steps: the collision comes before any step
    for extra in ([], ["--set", "hidden=16,16"]):  # two configs, one second
        code, _, err = run_cli([*short, *extra], capsys, monkeypatch)
        assert code == 0, err
    folders = sorted(p.as_posix() for p in Path("runs").iterdir())
    assert len(folders) == 2 and all(SHAPE.fullmatch(f) for f in folders), folders
    hidden = {tuple(json.loads(Path(f, "config.json").read_text())["hyperparameters"]["hidden"])
              for f in folders}  # fmt: skip
    assert hidden == {(32, 32), (16, 16)}
