"""The replay rows mirrored on the accelerator (issue 13): the same mini-batches as the host
buffer, so a run's results do not depend on where the rows live. Forced on here, on the CPU."""

from __future__ import annotations

import numpy as np
import pytest
from helpers import final_state_bytes, tiny_config, without_rates

from m2td3.algorithms import EnvSpec
from m2td3.errors import M2TD3Error
from m2td3.run_folder import read_metrics
from m2td3.training import buffer as buffer_module
from m2td3.training.buffer import DeviceMirror, ReplayBuffer, device_buffer_wanted
from m2td3.training.loop import train, train_seeds

SPEC = EnvSpec(3, 2, 1.0, np.array([0.0]), np.array([5.0]), np.array([1.0]))


def _add(buffer: ReplayBuffer, rng: np.random.Generator) -> None:
    buffer.add(rng.normal(size=3), rng.normal(size=2), rng.normal(), rng.normal(size=3), 0.0, [2.0])


def test_the_mirror_holds_the_host_rows_and_gathers_the_host_batch():
    rng = np.random.default_rng(0)
    buffers = [ReplayBuffer(7, SPEC), ReplayBuffer(7, SPEC)]
    _add(buffers[0], rng)  # resumed contents are uploaded when the mirror is built
    _add(buffers[1], rng)
    mirror = DeviceMirror(buffers)
    for step in range(12):  # past the capacity: the ring wraps on both sides
        for b in buffers:
            _add(b, rng)
        if step % 3:
            assert mirror.store_and_sample(None) is None
            continue
        indices = [b.sample_indices(rng, 5) for b in buffers]
        batch = mirror.store_and_sample(indices)
        expected = np.stack([b.rows[i] for b, i in zip(buffers, indices)])
        np.testing.assert_array_equal(np.asarray(batch), expected)
    np.testing.assert_array_equal(np.asarray(mirror.rows), np.stack([b.rows for b in buffers]))


def test_the_choice_follows_the_backend_unless_forced(monkeypatch):
    monkeypatch.delenv("M2TD3_DEVICE_BUFFER", raising=False)
    assert device_buffer_wanted() is False  # the CPU backend keeps the host path
    monkeypatch.setenv("M2TD3_DEVICE_BUFFER", "1")
    assert device_buffer_wanted() is True
    monkeypatch.setenv("M2TD3_DEVICE_BUFFER", "yes")
    with pytest.raises(M2TD3Error, match="must be auto, 0 or 1"):
        device_buffer_wanted()


def _count_mirror_batches(monkeypatch) -> list[int]:
    calls: list[int] = []
    original = DeviceMirror.store_and_sample

    def counting(self, indices):
        calls.append(indices is not None)
        return original(self, indices)

    monkeypatch.setattr(buffer_module.DeviceMirror, "store_and_sample", counting)
    return calls


@pytest.mark.long
def test_a_run_with_the_mirror_equals_the_host_run_also_after_resume(tmp_path, monkeypatch):
    monkeypatch.setenv("M2TD3_DEVICE_BUFFER", "0")
    host = train(tiny_config(), tmp_path / "host")
    monkeypatch.setenv("M2TD3_DEVICE_BUFFER", "1")
    calls = _count_mirror_batches(monkeypatch)
    cut = tmp_path / "mirror"
    train(tiny_config(), cut, stop_after=620)
    train(tiny_config(), cut, resume=True)  # the mirror is rebuilt from the restored buffer
    assert len(calls) >= 900 and sum(calls) > 600  # every step (some twice, after the resume)
    assert final_state_bytes(cut) == final_state_bytes(host.run_dir)
    assert without_rates(read_metrics(cut)) == without_rates(read_metrics(host.run_dir))


@pytest.mark.long
def test_k_seeds_with_the_mirror_equal_k_seeds_on_the_host(tmp_path, monkeypatch):
    config = tiny_config(steps=400)
    monkeypatch.setenv("M2TD3_DEVICE_BUFFER", "0")
    host = train_seeds(config, [3, 4], [tmp_path / "h3", tmp_path / "h4"])
    monkeypatch.setenv("M2TD3_DEVICE_BUFFER", "1")
    mirrored = train_seeds(config, [3, 4], [tmp_path / "m3", tmp_path / "m4"])
    for a, b in zip(host, mirrored):
        assert final_state_bytes(a.run_dir) == final_state_bytes(b.run_dir)
