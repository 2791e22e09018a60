"""Every path of a run folder, its naming, checkpoint resolution and the checksum manifest.

::

    RUN/config.json                      the resolved configuration (TrainConfig)
    RUN/metrics.jsonl, RUN/tensorboard/  training logs
    RUN/summary.json                     written when training finishes
    RUN/.lock                            held by the one process writing the folder
    RUN/checkpoints/policy_<step>.msgpack, adversary_<step>.msgpack
    RUN/checkpoints/state_<step>/        learner.msgpack, buffer.npz, loop.json
    RUN/checkpoints/state_latest.json    points at the complete state folder
    RUN/checkpoints/manifest.json        SHA-256 of every checkpoint and state file
    RUN/evaluation/grid_<step>.npz|json, search_<step>.npz, summary.json
    RUN/adversarial/attack_<m>/ (a run folder of its own), records.json, summary.json
    RUN/videos/, RUN/report/
"""

from __future__ import annotations

import os
import re
import secrets
import time
from collections.abc import Iterable
from pathlib import Path
from typing import Literal

from m2td3.errors import M2TD3Error, describe_os_error
from m2td3.run_folder.files import (
    check_inside,
    read_json,
    read_json_object,
    refuse_links_out,
    sha256_of,
    write_json,
)
from m2td3.scenarios.backends import apart_suffix

STEP_DIGITS = 9
_CHECKPOINT = re.compile(r"^(policy|adversary)_(\d{9})\.msgpack$")
_STATE = re.compile(r"^state_(\d{9})$")

Checkpoints = Literal["last", "all"] | list[int] | int
#: The manifest's entry for the run's configuration, recorded when the run starts.
CONFIG_KEY = "config.json"


def run_name(scenario: str, algorithm: str, seed: int, stamp: str | None = None) -> str:
    """``<scenario>__<algorithm>__s<seed>`` (a sweep's job, a seed of ``--seeds``), with a time
    stamp for a run started without ``--run-dir``."""
    name = f"{scenario}__{algorithm}__s{seed}"
    return name if stamp is None else f"{name}__{stamp}"


#: Random hex digits after a default folder's time stamp.
STAMP_SUFFIX_DIGITS = 6


def default_run_dir(scenario: str, algorithm: str, seed: int, root: Path = Path("runs")) -> Path:
    """``runs/<scenario>__<algorithm>__s<seed>__<time>-<suffix>``: the time for people, the
    random suffix so two runs started in the same second (two terminals, two ``m2td3.train``
    calls in a loop) never land in one folder the user did not choose; a name that exists
    already is drawn again."""
    stamp = time.strftime("%Y%m%d-%H%M%S")
    while True:
        suffix = secrets.token_hex(STAMP_SUFFIX_DIGITS // 2)
        folder = Path(root) / run_name(scenario, algorithm, seed, f"{stamp}-{suffix}")
        if not os.path.lexists(folder):  # never raises: an unreadable root is the trainer's error
            return folder


class RunFolder:
    """The layout of one run folder. Paths only; no file is read or written on construction.

    Every path is handed out checked (:func:`~m2td3.run_folder.files.check_inside`): one that is,
    or passes through, a symbolic link leading out of the folder is refused in one line naming
    the link, so nothing reads, writes or deletes through it. The locks' paths check the whole
    folder first (:func:`~m2td3.run_folder.files.refuse_links_out`): every process that writes
    a run folder takes one of them before its first write."""

    def __init__(self, root: Path):
        self.root = Path(root)
        self._evaluation_name = "evaluation"

    def __repr__(self) -> str:
        return f"RunFolder({str(self.root)!r})"

    def inside(self, *parts: str) -> Path:
        """``root/parts…``, refused when a symbolic link on the way leads out of the folder."""
        return check_inside(self.root, self.root.joinpath(*parts))

    @property
    def config(self) -> Path:
        return self.inside("config.json")

    @property
    def metrics(self) -> Path:
        return self.inside("metrics.jsonl")

    @property
    def tensorboard(self) -> Path:
        return self.inside("tensorboard")

    @property
    def summary(self) -> Path:
        return self.inside("summary.json")

    @property
    def lock_file(self) -> Path:
        """Held by the one process writing the folder; no link in the folder may lead out."""
        refuse_links_out(self.root)
        return self.inside(".lock")

    @property
    def checkpoints(self) -> Path:
        return self.inside("checkpoints")

    @property
    def state_pointer(self) -> Path:
        return self.inside("checkpoints", "state_latest.json")

    @property
    def manifest_file(self) -> Path:
        return self.inside("checkpoints", "manifest.json")

    @property
    def evaluation(self) -> Path:
        return self.inside(self._evaluation_name)

    @property
    def evaluation_summary(self) -> Path:
        return self.inside(self._evaluation_name, "summary.json")

    @property
    def evaluation_lock(self) -> Path:
        """Held by the one process writing evaluation/ (an evaluation may run beside training);
        no link in the folder may lead out (an evaluation also writes the run's logs)."""
        refuse_links_out(self.root)
        return self.inside(self._evaluation_name, ".lock")

    @property
    def adversarial(self) -> Path:
        return self.inside("adversarial")

    @property
    def adversarial_summary(self) -> Path:
        return self.inside("adversarial", "summary.json")

    @property
    def external(self) -> Path:
        """Written by ``m2td3 evaluate --policy``: an evaluated policy from elsewhere."""
        return self.inside("external.json")

    @property
    def videos(self) -> Path:
        return self.inside("videos")

    @property
    def report(self) -> Path:
        return self.inside("report")

    @property
    def demo_marker(self) -> Path:
        """Written by ``m2td3 demo`` into its own run."""
        return self.inside("demo.json")

    def on_backend(self, backend: str) -> RunFolder:
        """The same run with the evaluation folder of a physics backend: ``evaluation/`` for
        the exact ones, ``evaluation-mjx/`` for ``mjx`` (``apart_suffix``). An approximate
        backend's results live apart (their own grids, summary, lock and learning curve), so
        they are never mixed with the native ones a paper table is made of
        (docs/scenarios.md)."""
        view = RunFolder(self.root)
        view._evaluation_name = f"evaluation{apart_suffix(backend)}"
        return view

    # -- what kind of folder (asking never reads through a link: the files are refused when used)
    def is_run(self) -> bool:
        return (self.root / "config.json").is_file()

    def is_external(self) -> bool:
        """A folder of `m2td3 evaluate --policy MODULE:ATTR` (no training run behind it)."""
        return (self.root / "external.json").is_file()

    def finished(self) -> bool:
        return (self.root / "summary.json").is_file()

    def in_use(self) -> bool:
        """Whether a live process holds the run folder (a training, most likely)."""
        from m2td3.run_folder.lock import is_locked

        return is_locked(self.root / ".lock")  # a link there is refused when a writer locks

    def recorded_policy_steps(self) -> list[int]:
        """Policy steps whose file the manifest lists: the checkpoints a training has finished
        writing (the entry is recorded after the file is complete)."""
        if not self.manifest_file.exists():
            return []
        manifest = self.manifest()
        return [s for s in self.policy_steps() if self._key(self.policy(s)) in manifest]

    def evaluated(self) -> bool:
        return (self.root / self._evaluation_name / "summary.json").is_file()

    # -- checkpoints ---------------------------------------------------------------------------
    def policy(self, step: int) -> Path:
        return self.inside("checkpoints", f"policy_{step:0{STEP_DIGITS}d}.msgpack")

    def adversary(self, step: int) -> Path:
        return self.inside("checkpoints", f"adversary_{step:0{STEP_DIGITS}d}.msgpack")

    def _steps(self, kind: str) -> list[int]:
        if not self.checkpoints.is_dir():
            return []
        steps = []
        for path in self.checkpoints.iterdir():
            match = _CHECKPOINT.match(path.name)  # stray names (policy_abc.msgpack) are ignored
            if match and match.group(1) == kind and path.is_file():
                steps.append(int(match.group(2)))
        return sorted(steps)

    def policy_steps(self) -> list[int]:
        return self._steps("policy")

    def adversary_steps(self) -> list[int]:
        return self._steps("adversary")

    def resolve_checkpoints(self, which: Checkpoints) -> list[int]:
        """``last``, ``all``, one step or a list of steps -> existing policy steps, ascending."""
        if not self.root.is_dir():
            raise M2TD3Error(f"no run folder at {self.root}")
        available = self.policy_steps()
        if not available:
            raise M2TD3Error(f"run {self.root} has no policy checkpoint yet")
        if which == "last":
            return [available[-1]]
        if which == "all":
            return available
        wanted = [which] if isinstance(which, int) else list(which)
        missing = sorted(set(wanted) - set(available))
        if not wanted or missing:
            raise M2TD3Error(
                f"run {self.root} has no checkpoint at step {', '.join(map(str, missing))}; "
                f"choose last, all or steps among {', '.join(map(str, available))}"
            )
        return sorted(set(wanted))

    # -- full training states ------------------------------------------------------------------
    def state_dir(self, step: int) -> Path:
        return self.inside("checkpoints", f"state_{step:0{STEP_DIGITS}d}")

    def state_dirs(self) -> list[Path]:
        if not self.checkpoints.is_dir():
            return []
        return sorted(p for p in self.checkpoints.iterdir() if _STATE.match(p.name) and p.is_dir())

    def latest_state_dir(self) -> Path | None:
        """The state folder named by the pointer (None: no state saved yet); the name must be a
        state folder inside this run's checkpoints."""
        if not self.state_pointer.exists():
            return None
        pointer = read_json_object(
            self.state_pointer, "training state pointer", {"step": int, "folder": str}
        )
        name = pointer["folder"]
        if not _STATE.match(name) or not (self.checkpoints / name).is_dir():
            raise M2TD3Error(
                f"corrupt training state pointer {self.state_pointer}: {name!r} is not a state "
                f"folder inside {self.checkpoints}"
            )
        return self.inside("checkpoints", name)

    def point_at_state(self, step: int) -> None:
        write_json(self.state_pointer, {"step": step, "folder": self.state_dir(step).name})

    # -- evaluations ---------------------------------------------------------------------------
    def grid(self, step: int) -> Path:
        """Stem of ``grid_<step>.npz`` and ``grid_<step>.json`` (both checked)."""
        stem = f"grid_{step:0{STEP_DIGITS}d}"
        for suffix in (".npz", ".json"):
            self.inside(self._evaluation_name, stem + suffix)
        return self.inside(self._evaluation_name, stem)

    def search(self, step: int) -> Path:
        return self.inside(self._evaluation_name, f"search_{step:0{STEP_DIGITS}d}.npz")

    def attack(self, index: int) -> RunFolder:
        return RunFolder(self.inside("adversarial", f"attack_{index}"))

    def attack_records(self, index: int) -> Path:
        return self.inside("adversarial", f"attack_{index}", "records.json")

    def video(self, label: str) -> Path:
        return self.inside("videos", f"omega_{label}.mp4")

    # -- checksums -----------------------------------------------------------------------------
    def manifest(self) -> dict[str, str]:
        if not self.manifest_file.exists():
            return {}
        data = read_json(self.manifest_file, "checksum manifest")
        if not isinstance(data, dict) or not all(isinstance(v, str) for v in data.values()):
            raise M2TD3Error(f"corrupt checksum manifest {self.manifest_file}")
        return data

    def key(self, path: Path) -> str:
        """A file's name in the manifest: its path relative to the run folder."""
        return self._key(path)

    def _key(self, path: Path) -> str:
        return Path(path).relative_to(self.root).as_posix()

    def record(self, paths: Iterable[Path], drop: Iterable[Path] = ()) -> None:
        """Add the SHA-256 of freshly written files (and forget removed ones). The first record
        of a run also records ``config.json`` (never updated afterwards: an edit is refused)."""
        manifest = self.manifest()
        for path in drop:
            prefix = self._key(path)
            manifest = {k: v for k, v in manifest.items() if not k.startswith(prefix)}
        for path in paths:
            manifest[self._key(path)] = sha256_of(path)
        if CONFIG_KEY not in manifest and self.config.is_file():
            manifest[CONFIG_KEY] = sha256_of(self.config)
        write_json(self.manifest_file, dict(sorted(manifest.items())))

    def _require_manifest(self) -> dict[str, str]:
        if not self.manifest_file.exists():
            raise M2TD3Error(
                f"run {self.root} has no checksum manifest ({self.manifest_file}), so its files "
                f"cannot be checked; run `m2td3 verify {self.root} --rebuild-manifest` to record "
                "them as they are now"
            )
        return self.manifest()

    def verify(self, path: Path, what: str) -> str:
        """The file's SHA-256, checked against the manifest: a file it does not list (copied
        in, or from a run without a manifest) is refused."""
        path = Path(path)
        if not path.is_file():
            raise M2TD3Error(f"missing {what}: {path}")
        manifest = self._require_manifest()
        digest = sha256_of(path)
        expected = manifest.get(self._key(path))
        if expected is None:
            raise M2TD3Error(
                f"{what} {path} is not in the run's checksum manifest ({self.manifest_file}): "
                "this run did not write it; remove it (or restore the run's own file)"
            )
        if expected != digest:
            raise M2TD3Error(
                f"{what} {path} is corrupt: its SHA-256 differs from the one recorded when it was "
                f"written ({self.manifest_file}); restore it from a copy or retrain"
            )
        return digest

    def config_changed(self) -> bool:
        """Whether ``config.json`` differs from the one recorded when the run started (False
        when no hash was recorded yet: a run before its first checkpoint, or an old run)."""
        if not self.manifest_file.exists() or not self.config.is_file():
            return False
        expected = self.manifest().get(CONFIG_KEY)
        return expected is not None and expected != sha256_of(self.config)

    def checkable_files(self) -> list[Path]:
        """What the manifest of a complete run lists: the config, every policy and adversary
        checkpoint and the files of the state the pointer names."""
        files = [self.config] if self.config.is_file() else []
        if self.checkpoints.is_dir():
            files += sorted(
                p for p in self.checkpoints.iterdir() if _CHECKPOINT.match(p.name) and p.is_file()
            )
        try:
            states = [s for s in [self.latest_state_dir()] if s is not None]
        except M2TD3Error:  # a damaged pointer: every state folder (resuming refuses it anyway)
            states = self.state_dirs()
        for state in states:
            files += sorted(p for p in state.iterdir() if p.is_file())
        return files

    def check_all(self) -> list[str]:
        """Every problem of the folder's files against the manifest (empty: all verified)."""
        manifest = self._require_manifest()
        problems = []
        for key, digest in manifest.items():
            path = self.inside(*Path(key).parts)
            if not path.is_file():
                problems.append(f"{key} is missing")
            elif sha256_of(path) != digest:
                what = "was edited" if key == CONFIG_KEY else "is corrupt"
                problems.append(f"{key} {what} (its SHA-256 differs from the recorded one)")
        for path in self.checkable_files():
            if self._key(path) not in manifest and self._key(path) != CONFIG_KEY:
                problems.append(f"{self._key(path)} is not in the manifest")
        return problems

    def rebuild_manifest(self, steps: int) -> tuple[list[str], list[str]]:
        """A manifest for a folder that has none: the SHA-256 of the files as they are now.
        Checkpoints beyond the run's ``steps`` are not recorded. Returns (recorded, skipped)."""
        if self.manifest_file.exists():
            raise M2TD3Error(
                f"run {self.root} already has a checksum manifest; `m2td3 verify {self.root}` "
                "checks it (a manifest is never rewritten)"
            )
        recorded, skipped = {}, []
        for path in self.checkable_files():
            match = _CHECKPOINT.match(path.name)
            if match and int(match.group(2)) > steps:
                skipped.append(self._key(path))
                continue
            recorded[self._key(path)] = sha256_of(path)
        write_json(self.manifest_file, dict(sorted(recorded.items())))
        return sorted(recorded), skipped


class ReportFolder:
    """The files ``m2td3 report`` writes (``--out``, or ``RUN/report`` for the demo)."""

    def __init__(self, root: Path):
        self.root = Path(root)
        self.lock_file = self.root / ".lock"
        self.table_md = self.root / "table.md"
        self.table_csv = self.root / "table.csv"
        self.table9_md = self.root / "table9.md"
        self.table9_csv = self.root / "table9.csv"
        self.stats_md = self.root / "stats.md"
        self.stats_csv = self.root / "stats.csv"

    def figure(self, kind: str, subject: str) -> Path:
        """``<kind>_<subject>.png``, e.g. learning_curves_Hopper-1.png."""
        return self.root / f"{kind}_{subject}.png"


def run_folders(
    paths: list[Path], unreadable: list[tuple[Path, str]] | None = None
) -> list[RunFolder]:
    """Every run folder and external evaluation (``evaluate --policy``) under ``paths``, at any
    depth (``runs/`` finds ``runs/sweep/<run>`` and ``runs/external/<policy>``), in path order. A
    run's own subfolders (checkpoints, evaluation, …) and hidden folders (``.git``, ``.venv``)
    are not searched; a folder reached twice (a symbolic link) is listed once.

    A folder that cannot be read (no permission, a path too long) is appended to
    ``unreadable`` as (folder, reason) and the search goes on; without ``unreadable`` it is one
    :class:`M2TD3Error` naming the folder, since a run inside it would be missed unsaid. The
    search is iterative, so a tree of any depth is walked without exhausting Python's stack."""
    found: list[RunFolder] = []
    seen: set[tuple[int, int]] = set()  # (device, inode): one folder under two names

    def cannot_read(folder: Path, error: OSError) -> None:
        reason = error.strerror or str(error)
        if unreadable is None:
            raise M2TD3Error(
                f"cannot read the folder {folder} ({reason}), so runs inside it cannot be "
                "found; make it readable, or give the run folders themselves"
            ) from None
        unreadable.append((folder, f"cannot read this folder ({reason}): runs inside it are "
                                   "not reported"))  # fmt: skip

    for top in paths:
        top = Path(top)
        try:
            os.stat(top)
        except (FileNotFoundError, NotADirectoryError):
            raise M2TD3Error(f"no such run or folder: {top}") from None
        except OSError as error:  # an unsearchable folder above it: say which
            raise M2TD3Error(describe_os_error(error)) from None
        if not top.is_dir():
            raise M2TD3Error(f"{top} is a file; give run folders or folders holding them")
        stack = [top]  # depth first, children in name order: the order a recursion would give
        while stack:
            path = stack.pop()
            try:
                status = os.stat(path)
                if (status.st_dev, status.st_ino) in seen:
                    continue
                seen.add((status.st_dev, status.st_ino))
                folder = RunFolder(path)
                if folder.is_run() or folder.is_external():
                    found.append(folder)
                    continue
                children = sorted(
                    p for p in path.iterdir() if p.is_dir() and not p.name.startswith(".")
                )
            except OSError as error:
                cannot_read(path, error)
                continue
            stack.extend(reversed(children))
    return found
