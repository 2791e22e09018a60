"""The training progress display shared by both loops (off-policy and RARL-TRPO)."""

from __future__ import annotations

from m2td3.console import bar_console
from m2td3.run_folder import TrainConfig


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
