"""Single-seed training is bit-identical to the code before the run-folder and loop rewrite
(issues 10 and 15): digests of the final networks, produced at commit 86fb2a9 on this machine's
CPU (x86-64, jax 0.10.2) with the same tiny configs. A different JAX/XLA build may round
differently; then regenerate the digests from that commit with the same configurations.

``official-code`` gained D8 and D9 after that commit (deliberate changes of behaviour); its digest
is checked with both turned back off, which is what that commit trained."""

from __future__ import annotations

import hashlib

import jax
import numpy as np
import pytest

from m2td3.run_folder import TrainConfig
from m2td3.training.loop import train

REFERENCE = {
    "m2td3/paper": "684969928936d845c4caf7ef33717a59204e8727e3d3faf751a9d8eb34cb2a96",
    "m2td3/official-code": "758d2ed2c10697e8d3b346d8122c8f3eca71857535c4cc26fa13a0f583d99b2a",
    "td3/paper": "cb68ed34b3321fdc5eae3dee89ac469148ed68cfa3a24bf67024ec7ba616dad1",
    "rarl-ddpg/paper": "f289df30b9bc42d62e0d02705daacf5b1649c59e92fda20cf68c36490db79dc1",
    "soft-m2td3/paper": "542421c5caca95521b96028ced30393796492b447a8b4514c43c0e9c5445c15c",
}


@pytest.mark.skipif(jax.__version__ != "0.10.2", reason="digests were made with jax 0.10.2")
@pytest.mark.parametrize("name", sorted(REFERENCE))
def test_final_networks_match_the_reference_digest(name, tmp_path):
    algorithm, preset = name.split("/")
    added_later = {"action_noise_shared": False, "reset_seed": "per_episode"}  # D8, D9
    config = TrainConfig.create(
        "InvertedPendulum-1", algorithm, seed=3, preset=preset, steps=600,
        checkpoint_interval=300, log_interval=100,
        overrides={"start_steps": 200, "batch_size": 32, "hidden": (16, 16),
                   "rarl_phase_steps": 150, **added_later},
    )  # fmt: skip
    nets = jax.device_get(train(config, tmp_path / "run").state.nets)
    digest = hashlib.sha256()
    for part in ("actor", "actor_target", "critic", "critic_target"):
        digest.update(np.asarray(getattr(nets, part)).tobytes())
    assert digest.hexdigest() == REFERENCE[name]
