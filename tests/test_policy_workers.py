"""The policy inside the evaluation workers (issue 30, part 1): the grid is the lockstep
engine's, bit for bit, for any worker count, wave size and backend, for a run's policy and for an
external one; a failing or dying worker is one line and leaves no process behind."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest

from m2td3.errors import M2TD3Error
from m2td3.evaluation.external import load_external_policy
from m2td3.evaluation.grid import evaluate_policy
from m2td3.run_folder import TrainConfig, load_policy
from m2td3.training.loop import train

SCENARIO = "Hopper-2"  # a hopper driven by tanh(obs) falls within tens of steps, at varied times

#: Row-wise, but its last bits depend on the batch shape and the row's position (as XLA's
#: kernels may), so any change of block shape or row would show in the returns.
SHAPE_SENSITIVE = """
import os
import numpy as np

MAIN = {main}

def make_act():
    def act(obs):
        if os.environ.get("DIE_IN_WORKER") and os.getpid() != MAIN:
            os._exit(3)
        if os.environ.get("FAIL_IN_WORKER") and os.getpid() != MAIN:
            raise RuntimeError("no GPU here")
        obs = np.asarray(obs, np.float64)
        rows = np.arange(len(obs))[:, None]
        return np.tanh(obs[:, :3] + 1e-9 * np.sin(7.0 * len(obs) + rows))
    return act
"""


@pytest.fixture
def external(tmp_path):
    path = tmp_path / "shape_sensitive.py"
    path.write_text(SHAPE_SENSITIVE.format(main=os.getpid()))
    act, _ = load_external_policy(f"{path}:make_act", SCENARIO)
    return act


def grid(act, scenario=SCENARIO, points=2, episodes=3, **kwargs):
    return evaluate_policy(act, scenario, points, episodes, seed=3, **kwargs)


def assert_same(a, b):
    for name in ("returns", "lengths", "reference_returns", "reference_lengths"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name), err_msg=name)


@pytest.mark.long
def test_an_external_policy_in_the_workers_gives_the_lockstep_bits(external):
    baseline = grid(external, workers=1, wave_size=100)  # one process, everything resident
    assert len(np.unique(baseline.returns)) == baseline.returns.size  # nothing trivially equal
    assert len(np.unique(baseline.lengths)) > 3  # ragged ends inside waves
    for workers in (2, 3):
        for wave_size in (1, 4, 7, 100):
            assert_same(grid(external, workers=workers, wave_size=wave_size), baseline)
    for backend in ("native", "gymnasium"):
        assert_same(grid(external, workers=2, wave_size=4, backend=backend), baseline)


def test_the_same_policy_called_here_gives_the_same_bits(external):
    """The lockstep engine across workers (a function that cannot be shipped) agrees too."""

    def plain(obs):
        return external(obs)

    assert_same(grid(plain, workers=2, wave_size=4), grid(external, workers=2, wave_size=4))


def test_a_runs_policy_in_the_workers_gives_the_lockstep_bits(tmp_path):
    config = TrainConfig.create(
        "InvertedPendulum-1", "td3", steps=300, checkpoint_interval=300,
        overrides={"start_steps": 100, "hidden": (8, 8), "batch_size": 16, "buffer_size": 1000},
    )  # fmt: skip
    train(config, tmp_path / "run")
    act = load_policy(tmp_path / "run")
    assert act.worker_spec["sha256"] == act.sha256
    baseline = grid(act, "InvertedPendulum-1", points=5, episodes=4, workers=1, wave_size=100)
    for workers, wave_size in ((2, 1), (2, 7), (3, 32)):
        again = grid(act, "InvertedPendulum-1", points=5, episodes=4, workers=workers,
                     wave_size=wave_size)  # fmt: skip
        assert_same(again, baseline)


def _workers_alive() -> list[int]:
    found = []
    for entry in Path("/proc").iterdir() if Path("/proc").is_dir() else []:
        try:
            words = (entry / "cmdline").read_bytes().split(b"\0")
            ppid = int((entry / "stat").read_text().rsplit(")", 1)[1].split()[1])
        except (OSError, ValueError, IndexError):
            continue
        if b"m2td3.evaluation.policy_worker" in words and ppid == os.getpid():
            found.append(int(entry.name))
    return found


def test_a_policy_that_fails_in_a_worker_is_one_line(external, monkeypatch):
    monkeypatch.setenv("FAIL_IN_WORKER", "1")
    with pytest.raises(M2TD3Error) as error:
        grid(external, workers=2, wave_size=4)
    assert "failed on an observation batch: RuntimeError('no GPU here')" in str(error.value)
    assert "\n" not in str(error.value) and _workers_alive() == []


def test_a_worker_that_dies_is_one_line(external, monkeypatch):
    monkeypatch.setenv("DIE_IN_WORKER", "1")
    with pytest.raises(M2TD3Error, match="an evaluation worker died") as error:
        grid(external, workers=2, wave_size=4)
    assert "\n" not in str(error.value) and _workers_alive() == []


def test_a_policy_changed_under_the_evaluation_is_refused(external):
    external.worker_spec = {**external.worker_spec, "sha256": "0" * 64}
    with pytest.raises(M2TD3Error, match="changed while it was evaluated"):
        grid(external, workers=2, wave_size=4)
    assert _workers_alive() == []


@pytest.mark.long
def test_a_pool_keeps_its_workers_across_requests_with_the_same_bits(external):
    """The rounds of an adaptive evaluation share one pool: the workers started for the first
    request answer the next ones (the same processes), and each request's bits are those of a
    request on fresh workers."""
    from m2td3.evaluation.engine import rollout_seed, run_episodes, worker_pool
    from m2td3.scenarios import get_scenario

    info = get_scenario(SCENARIO)
    omegas = [info.uncertainty_set.grid(2)[i % 4] for i in range(12)]
    seeds = [rollout_seed(5, i, 0) for i in range(12)]
    fresh = run_episodes(external, info, omegas, seeds, 2, wave_size=3, rows=range(12), block=12)
    with worker_pool(external, info, 2, None, 12, 12) as pool:
        first = run_episodes(external, info, omegas, seeds, 2, wave_size=3, rows=range(12),
                             block=12, pool=pool)  # fmt: skip
        started = sorted(_workers_alive())
        assert len(started) == 2
        part = run_episodes(external, info, omegas[4:9], seeds[4:9], 2, wave_size=3,
                            rows=range(4, 9), block=12, pool=pool)  # fmt: skip
        assert sorted(_workers_alive()) == started  # the same processes
    assert _workers_alive() == []
    for got, want in zip(first, fresh):
        np.testing.assert_array_equal(got, want)
    for got, want in zip(part, fresh):
        np.testing.assert_array_equal(got, want[4:9])
    assert worker_pool(lambda obs: obs, info, 2, None, 12, 12) is None  # a plain function
    assert worker_pool(external, info, 1, None, 12, 12) is None  # one worker: in this process
    assert worker_pool(external, info, None, None, 12, 12) is None  # by default, too few episodes
