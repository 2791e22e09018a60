"""Where the package's progress bars draw: the terminal's console, or a wide one for a log file.

Shared by the training's and the evaluation's bars, on the bottom floor so neither machinery
package imports the other (docs/architecture.md)."""

from __future__ import annotations

import sys
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from rich.console import Console

#: Columns of a bar's line when the output is not a terminal (a log file, a pipe): rich would
#: take 80 and cut the numbers short ("600/6…"); a log gets the whole line.
LOG_WIDTH = 200


def bar_console() -> Console:
    """The console a progress bar draws on: the terminal's, or a wide one for a log file (rich
    then writes the bar once, as one whole line, when it stops)."""
    from rich.console import Console

    return Console(width=None if sys.stdout.isatty() else LOG_WIDTH)
