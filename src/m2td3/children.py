"""The one way the package starts a child process, and what every child does first.

The children are Python processes of the package's own modules: the vector env's workers
(``m2td3.scenarios.worker``), the evaluation's policy workers (``m2td3.evaluation.policy_worker``),
the background evaluator of ``train --evaluate-every`` and the sweep's jobs
(``m2td3.workflows.jobs``, given a job spec).
:func:`start` starts each of them the same way, and :func:`as_child` runs first in each, before
the module is imported:

- **One thread of work** (:func:`environment`): OpenMP, MKL and OpenBLAS at one thread, XLA's
  CPU client single-threaded unless the user set ``XLA_FLAGS``: the parent sizes the number of
  children to the cores.
- **No working folder on ``sys.path``**: ``python -P``, then the module run as ``__main__``.
  ``python -m MODULE`` alone puts the working folder first on the path, so a ``json.py`` in a
  run folder a user ``cd``'d into would run in every child. The user's ``PYTHONPATH`` is kept.
- **It dies with its parent**, however the parent ends (Ctrl-C, ``kill -TERM``, ``kill -9``), at
  once, in the middle of a computation too: every child holds the read end of a pipe (the
  *lifeline*) whose only write end is the parent's. The kernel closes that end when the parent
  dies, however it dies, and a daemon thread of the child, blocked reading the pipe, ends the
  child. Nothing runs between fork and exec (no ``preexec_fn``: with JAX loaded, Python would warn
  that a fork "will likely deadlock"), the death signal is not tied to the thread that started
  the child (as Linux's ``PR_SET_PDEATHSIG`` is), and pipes work on every POSIX system.
- **Optionally pinned to one CPU core** (the sweep's pinned jobs): the child sets its own
  affinity before it starts any thread of work.

A child ended this way leaves nothing half-written: every file the package writes is written
atomically, and the locks are released by the kernel.

This module sits on the bottom floor (docs/architecture.md) beside :mod:`m2td3.errors`, so that
every floor that starts a child (scenarios, evaluation, training, workflows) can import it; it
imports nothing of the package.
"""

from __future__ import annotations

import contextlib
import os
import stat
import subprocess
import sys
import threading
from collections.abc import Mapping
from typing import IO, Any, Literal, NoReturn

#: The environment variable that tells a child the descriptor of its lifeline.
LIFELINE = "M2TD3_LIFELINE_FD"
#: The environment variable that asks a child to pin itself to one CPU core.
CORE = "M2TD3_CPU_CORE"
#: Thread pools of numeric libraries, at one thread in every child.
ONE_THREAD = {"OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1"}
#: XLA's CPU client on one thread, unless the user set ``XLA_FLAGS`` (then theirs is kept).
SINGLE_THREAD_XLA = "--xla_cpu_multi_thread_eigen=false intra_op_parallelism_threads=1"

_lock = threading.Lock()
#: This process's lifeline: (the pid that made it, read end, write end); made on first use.
_lifeline: tuple[int, int, int] | None = None


def _lifeline_read_end() -> int:
    """The read end of this process's lifeline (the write end is never given to any child:
    os.pipe's descriptors are not inheritable, and only the read end is passed)."""
    global _lifeline
    with _lock:
        if _lifeline is None or _lifeline[0] != os.getpid():
            read, write = os.pipe()
            _lifeline = (os.getpid(), read, write)
        return _lifeline[1]


def _forget_lifeline_after_fork() -> None:
    """A process forked from this one (``multiprocessing``'s fork, a user's ``os.fork``) must not
    hold the write end: the children would outlive their parent while the copy lives."""
    global _lifeline, _lock
    _lock = threading.Lock()  # another thread may have held it at the fork
    if _lifeline is not None:
        for fd in _lifeline[1:]:
            with contextlib.suppress(OSError):
                os.close(fd)
        _lifeline = None


os.register_at_fork(after_in_child=_forget_lifeline_after_fork)


def environment(base: Mapping[str, str] | None = None) -> dict[str, str]:
    """The environment of a child: ``base`` (this process's by default) with one thread of work
    (:data:`ONE_THREAD`, and :data:`SINGLE_THREAD_XLA` unless ``XLA_FLAGS`` is set)."""
    env = {**(os.environ if base is None else base), **ONE_THREAD}
    env.setdefault("XLA_FLAGS", SINGLE_THREAD_XLA)
    env.pop(LIFELINE, None)
    env.pop(CORE, None)
    return env


def start(
    module: str,
    *args: str,
    stdin: int | IO[Any] | None = None,
    stdout: int | IO[Any] | None = None,
    stderr: int | IO[Any] | None = None,
    text: bool = False,
    core: int | None = None,
    new_session: bool = False,
) -> subprocess.Popen[Any]:
    """``module`` run as ``__main__`` with ``args``, as ``python -m module args…`` would, in a
    child that dies with this process, with one thread of work and without the working folder
    on its ``sys.path`` (the module doc). ``core``: pinned to that CPU core (Linux);
    ``new_session``: in a process group of its own (so that its own children can be killed
    with it)."""
    lifeline = _lifeline_read_end()
    env = environment()
    env[LIFELINE] = str(lifeline)
    if core is not None:
        env[CORE] = str(int(core))
    return subprocess.Popen(
        [sys.executable, "-P", "-c", _BOOTSTRAP.format(this=__file__), module, *args],
        stdin=stdin,
        stdout=stdout,
        stderr=stderr,
        text=text,
        env=env,
        pass_fds=(lifeline,),
        start_new_session=new_session,
    )


#: What a child runs first (``python -P -c``): this file's :func:`as_child`, loaded by its path
#: so that the parent's death is watched (and the core pinned) before the package and its
#: dependencies are imported, which takes seconds; then the module as ``__main__``.
_BOOTSTRAP = """\
import importlib.util, runpy, sys
spec = importlib.util.spec_from_file_location("_m2td3_child_start", {this!r})
start = importlib.util.module_from_spec(spec)
spec.loader.exec_module(start)
start.as_child()
sys.argv = sys.argv[1:]
runpy.run_module(sys.argv[0], run_name="__main__", alter_sys=True)
"""


def as_child() -> None:
    """First thing in a child :func:`start` started (before the module it runs is imported):
    end this process as soon as its parent is gone, and pin it to the core it was given. In a
    process started otherwise, or a second time, nothing."""
    core = os.environ.pop(CORE, "")
    if core.isdigit() and hasattr(os, "sched_setaffinity"):
        with contextlib.suppress(OSError):  # a core taken away since: run unpinned
            os.sched_setaffinity(0, {int(core)})
    text = os.environ.pop(LIFELINE, "")
    if not text.isdigit():
        return
    fd = int(text)
    try:
        if not stat.S_ISFIFO(os.fstat(fd).st_mode):
            return  # not a lifeline (the variable leaked into a process we did not start)
        os.set_inheritable(fd, False)  # this child's own children get lifelines of their own
    except OSError:
        return
    threading.Thread(target=_wait_for_parent, args=(fd,), name="lifeline", daemon=True).start()


def _wait_for_parent(fd: int) -> None:
    """Nothing is ever written into a lifeline: the read returns when the parent's end closes."""
    with contextlib.suppress(OSError):
        while os.read(fd, 1):
            pass
    os._exit(1)


def piped(child: subprocess.Popen[Any]) -> tuple[IO[bytes], IO[bytes]]:
    """The stdin and stdout of a child started with both piped (in binary): the protocol's
    ends, typed as present."""
    if child.stdin is None or child.stdout is None:
        raise ValueError("the child was started without stdin and stdout pipes")
    return child.stdin, child.stdout


def parent_gone() -> NoReturn:
    """In a child whose parent closed its pipes (it ended, or gave up on the child): end now,
    flushing nothing into them, so no ``BrokenPipeError`` is printed at exit."""
    os._exit(0)


def end(
    child: subprocess.Popen[Any],
    how: Literal["eof", "terminate", "kill"] = "eof",
    timeout: float = 30.0,
) -> None:
    """End a child and reap it: ``eof`` closes its stdin (a worker's cue to end) and waits,
    ``terminate`` sends SIGTERM, ``kill`` SIGKILL; one still running after ``timeout`` seconds
    is killed. Its pipes are closed."""
    if how != "eof":
        with contextlib.suppress(OSError):
            child.kill() if how == "kill" else child.terminate()
    if child.stdin is not None:
        with contextlib.suppress(OSError):
            child.stdin.close()
    try:
        child.wait(timeout=timeout)
    except subprocess.TimeoutExpired:
        child.kill()
        child.wait()
    for pipe in (child.stdout, child.stderr):
        if pipe is not None:
            with contextlib.suppress(OSError):
                pipe.close()
