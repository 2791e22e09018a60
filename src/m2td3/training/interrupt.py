"""Ctrl-C while training stops at the next step, never inside one.

Python raises ``KeyboardInterrupt`` at whatever bytecode runs when the signal arrives: inside a
log writer's lock, a queue's ``put`` or a ``with`` block before its cleanup is armed (CPython
cannot guarantee ``__exit__`` there), after which closing the run's files can wait forever on a
lock nobody will release. While the loop steps, :class:`StepBoundary` only notes the first
Ctrl-C and the loop raises it itself, between two steps (:meth:`StepBoundary.check`), where it
holds nothing. A second Ctrl-C is Python's own again (the previous handler is restored when the
first arrives), so a wedged process can still be interrupted at once.

It takes over only the default handler in the main thread: a notebook's or a user's own
handler, or Ctrl-C ignored by the parent shell, is left as it is.
"""

from __future__ import annotations

import signal
import threading
from types import FrameType, TracebackType
from typing import Any


class StepBoundary:
    """``with StepBoundary() as ctrl_c: ... ctrl_c.check()`` once per step."""

    def __init__(self) -> None:
        self.requested = False
        self.previous: Any = None
        self.installed = False

    def __enter__(self) -> StepBoundary:
        main = threading.current_thread() is threading.main_thread()
        if main and signal.getsignal(signal.SIGINT) is signal.default_int_handler:
            self.previous = signal.signal(signal.SIGINT, self._note)
            self.installed = True
        return self

    def _note(self, signum: int, frame: FrameType | None) -> None:
        self.requested = True
        signal.signal(signal.SIGINT, self.previous)  # a second Ctrl-C interrupts at once

    def check(self) -> None:
        """Raise the noted Ctrl-C here, between steps."""
        if self.requested:
            self.requested = False
            raise KeyboardInterrupt

    def __exit__(
        self,
        kind: type[BaseException] | None,
        error: BaseException | None,
        traceback: TracebackType | None,
    ) -> None:
        if self.installed and signal.getsignal(signal.SIGINT) == self._note:
            signal.signal(signal.SIGINT, self.previous)
        if kind is None:
            self.check()  # a Ctrl-C during the last step is not lost
