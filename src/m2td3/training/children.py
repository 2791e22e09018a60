"""Child processes that die with the process that started them (the background evaluator of
``train --evaluate-every``, the sweep's jobs), however it ends: Ctrl-C, ``kill -TERM``,
``kill -9``.

Two mechanisms, because no single one covers every platform: on Linux the kernel sends the child
SIGKILL when its parent dies (``prctl(PR_SET_PDEATHSIG)``, set between fork and exec); everywhere
the child is also told its parent's pid (``M2TD3_PARENT_PID``) and a daemon thread of the child
ends it when the parent is gone. A child killed either way leaves nothing half-written: every
file the project writes is written atomically, and the locks are released by the kernel."""

from __future__ import annotations

import ctypes
import os
import signal
import sys
import threading
import time

#: The environment variable that names the parent a child must not outlive.
PARENT_PID = "M2TD3_PARENT_PID"
#: How often the child looks at its parent (seconds).
WATCH_INTERVAL = 0.5


def die_with_parent() -> None:
    """``preexec_fn`` of a child: on Linux, SIGKILL when the parent dies (elsewhere nothing
    here; :func:`watch_parent` covers it)."""
    if not sys.platform.startswith("linux"):
        return
    libc = ctypes.CDLL(None, use_errno=True)
    libc.prctl(1, signal.SIGKILL)  # PR_SET_PDEATHSIG
    if os.getppid() == 1:  # the parent died between fork and prctl
        os._exit(1)


def child_environment(environ: dict[str, str] | None = None) -> dict[str, str]:
    """The environment of a child that must not outlive this process."""
    return {**(os.environ if environ is None else environ), PARENT_PID: str(os.getpid())}


def watch_parent() -> None:
    """In a child started with :func:`child_environment`: end this process as soon as the
    parent it names is gone (its parent pid changes: it was re-parented)."""
    text = os.environ.pop(PARENT_PID, "")
    if not text.isdigit():
        return
    parent = int(text)
    if os.getppid() != parent:  # gone already, or this is not that parent's child
        os._exit(1)

    def watch() -> None:
        while os.getppid() == parent:
            time.sleep(WATCH_INTERVAL)
        os._exit(1)

    threading.Thread(target=watch, name="m2td3-parent-watch", daemon=True).start()
