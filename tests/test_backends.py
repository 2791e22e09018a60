"""The one registry of physics backends (``m2td3.scenarios.backends``): a new backend is its
module and one entry, and everything above (the vector env, the evaluation request, the run
folder, the logs, the report's rows, the API's metric kinds) follows from the entry."""

from __future__ import annotations

import json

import numpy as np
import pytest

import m2td3
from m2td3.errors import M2TD3Error, NamesOptions
from m2td3.reporting.tables import collect
from m2td3.run_folder import RunFolder
from m2td3.run_folder.grid import GridEvaluation
from m2td3.run_folder.request import EvaluationRequest
from m2td3.scenarios import OmegaVectorEnv, get_scenario, native
from m2td3.scenarios.backends import (
    REGISTRY,
    Backend,
    apart_suffix,
    default_backend,
    evaluation_backends,
    exact_backends,
    get_backend,
    results_apart,
)


def test_the_registry_says_what_each_backend_promises():
    assert exact_backends() == ("native", "gymnasium")
    assert evaluation_backends() == ("native", "mjx")
    assert [apart_suffix(name) for name in ("native", "gymnasium", "mjx")] == ["", "", "-mjx"]
    assert results_apart("a-backend-of-another-version")  # never mixed with native results
    assert default_backend(get_scenario("Hopper-2")) == "native"
    assert not get_backend("mjx").adaptive and get_backend("native").adaptive
    with pytest.raises(M2TD3Error, match="backend must be one of native, gymnasium, mjx"):
        get_backend("warp")


@pytest.fixture
def twin(monkeypatch) -> Backend:
    """A backend added as one registry entry: native's dynamics under another name, inexact
    (so its results are kept apart) and without the adaptive evaluation."""
    backend = Backend(
        "twin", "native's dynamics under another name", exact=False, precision="float64",
        unsupported=get_backend("native").unsupported, dynamics=native.make_dynamics,
        evaluates=True, adaptive=False,
    )  # fmt: skip
    monkeypatch.setitem(REGISTRY, "twin", backend)
    return backend


def test_a_new_backend_is_one_registry_entry(twin, tmp_path):
    with (
        OmegaVectorEnv(2, "Hopper-2", backend="twin") as envs,
        OmegaVectorEnv(2, "Hopper-2") as ref,
    ):
        first = envs.reset(seed=3)[0]
        assert np.array_equal(first, ref.reset(seed=3)[0])
        actions = np.full((2, 3), 0.3)
        assert np.array_equal(envs.step(actions)[0], ref.step(actions)[0])
    assert EvaluationRequest.build(backend="twin").backend == "twin"
    with pytest.raises(NamesOptions, match="twin runs the full grid only"):
        EvaluationRequest.build(backend="twin", adaptive=True)

    run = m2td3.train("InvertedPendulum-1", "td3", steps=200, run_dir=tmp_path / "run",
                      checkpoint_interval=200, hidden=(8, 8), start_steps=50,
                      batch_size=16)  # fmt: skip
    native_worst = run.evaluate(points=2, episodes=1, workers=1)
    twin_worst = run.evaluate(points=2, episodes=1, workers=1, backend="twin")
    folder = RunFolder(run.path)
    assert folder.on_backend("twin").evaluation == run.path / "evaluation-twin"
    grid = GridEvaluation.load(folder.on_backend("twin").grid(200))
    assert np.array_equal(grid.returns, GridEvaluation.load(folder.grid(200)).returns)
    assert twin_worst.worst == native_worst.worst  # the same physics, kept apart all the same
    summary = json.loads(folder.on_backend("twin").evaluation_summary.read_text())
    assert summary["last"]["backend"] == "twin"
    assert [r["kind"] for r in run.metrics("eval-twin")] == ["eval-twin"]
    records, _ = collect([run.path], "evaluation")
    assert sorted(record.label.endswith(", twin backend") for record in records) == [False, True]
