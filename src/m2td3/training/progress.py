"""The training progress display shared by both loops (off-policy and RARL-TRPO)."""

from __future__ import annotations

import sys

from m2td3.run_folder import TrainConfig

#: Columns of the bar's line when the output is not a terminal (a log file, a pipe): rich would
#: take 80 and cut the numbers short ("600/6…"); a log gets the whole line.
LOG_WIDTH = 200


def bar_console():
    """The console a progress bar draws on: the terminal's, or a wide one for a log file (rich
    then writes the bar once, as one whole line, when it stops)."""
    from rich.console import Console

    return Console(width=None if sys.stdout.isatty() else LOG_WIDTH)


class Progress:
    """A rich progress bar with env-steps/s and the latest episode return."""

    def __init__(self, config: TrainConfig, completed: int):
        from rich.progress import (
            BarColumn,
            MofNCompleteColumn,
            Progress,
            TextColumn,
            TimeRemainingColumn,
        )

        self.progress = Progress(
            TextColumn(f"{config.algorithm} on {config.scenario} (seed {config.seed})"),
            BarColumn(),
            MofNCompleteColumn(),
            TextColumn("{task.fields[rate]}"),
            TextColumn("{task.fields[ret]}"),
            TimeRemainingColumn(),
            console=bar_console(),
        )
        self.task = self.progress.add_task(
            "train", total=config.steps, completed=completed, rate="", ret=""
        )
        self.progress.start()

    def update(self, step: int, rate: float, last_return: float | None) -> None:
        ret = "" if last_return is None else f"return {last_return:.1f}"
        self.progress.update(self.task, completed=step, rate=f"{rate:.0f} steps/s", ret=ret)

    def close(self) -> None:
        self.progress.stop()
