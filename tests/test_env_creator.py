"""A base env registered with a callable entry point builds as ``gymnasium.make`` builds it.

``scenarios.models.env_creator`` takes the registered entry point as Gymnasium does: a
``"module:attr"`` name is imported, a callable is used as it is (``load_env_creator`` alone
splits it as a string: an AttributeError before). Both the bare env and the native backend's
constructor defaults come from it.
"""

from __future__ import annotations

import gymnasium as gym
import pytest
from gymnasium.envs.mujoco.hopper_v5 import HopperEnv

from m2td3.errors import M2TD3Error
from m2td3.scenarios.models import env_creator, make_base_env
from m2td3.scenarios.native import env_constants

CALLABLE_ID = "m2td3-test/CallableHopper-v0"
NAMELESS_ID = "m2td3-test/VectorOnly-v0"


@pytest.fixture(scope="module", autouse=True)
def registered():
    gym.register(CALLABLE_ID, entry_point=HopperEnv, kwargs={"frame_skip": 5})
    # A vector-only registration: no entry point for one env.
    gym.register(NAMELESS_ID, vector_entry_point="gymnasium.vector:SyncVectorEnv")
    yield
    for env_id in (CALLABLE_ID, NAMELESS_ID):
        gym.registry.pop(env_id, None)


def test_a_callable_entry_point_builds_the_env_with_its_registered_kwargs():
    assert env_creator(CALLABLE_ID) is HopperEnv
    env = make_base_env(CALLABLE_ID)
    try:
        assert type(env) is HopperEnv and env.frame_skip == 5
    finally:
        env.close()
    constants = env_constants(CALLABLE_ID, {"reset_noise_scale": 0.1})
    assert constants["frame_skip"] == 5  # the registration's, over the class default 4
    assert constants["reset_noise_scale"] == 0.1  # the caller's, over both
    assert constants["terminate_when_unhealthy"] is True  # the class default


def test_a_named_entry_point_gives_the_same_defaults_as_before():
    # Hopper-v5 is registered by name; its class defaults are the constructor's.
    assert env_creator("Hopper-v5") is HopperEnv
    assert env_constants("Hopper-v5", {})["frame_skip"] == 4


def test_an_env_registered_without_an_entry_point_is_one_line():
    with pytest.raises(M2TD3Error, match="registered without an entry point"):
        make_base_env(NAMELESS_ID)
