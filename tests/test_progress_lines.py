"""A progress bar written to a log file (not a terminal) is whole lines (issue 31, item 7): rich
would lay it out at 80 columns and cut the counts short ("600/6…")."""

from __future__ import annotations

from m2td3.run_folder import TrainConfig
from m2td3.training.progress import Progress


def test_a_training_bar_in_a_log_file_is_one_whole_line(capsys):
    config = TrainConfig.create("HumanoidStandup-3", "m2td3-adv", steps=123_456_789)
    bar = Progress(config, 0)
    bar.update(123_456_789, 1234.5, -98765.4)
    bar.close()
    out = capsys.readouterr().out
    [line] = out.splitlines()
    assert "…" not in line
    for part in ("m2td3-adv on HumanoidStandup-3 (seed 0)", "123456789/123456789",
                 "1234 steps/s", "return -98765.4"):  # fmt: skip
        assert part in line, line
