"""Vector environments: every id with ``gymnasium.make_vec`` (sync and async), one ω per sub-env
on reset, ω kept through autoresets until changed, and domain randomisation as a wrapper."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

import m2td3  # noqa: F401  (registers the ids)
from m2td3.errors import M2TD3Error
from m2td3.scenarios import FORCE_SCENARIOS, SCENARIOS, RandomOmega
from m2td3.scenarios.env import UncertainEnv

MODES = ["sync", "async"]
EPISODE = 5  # a short time limit, so autoresets happen within a few steps
#: Hopper-2's Ω is [0.1, 3] (floor friction) × [0.1, 3] (torso mass); one row per sub-env.
HOPPER_OMEGAS = np.array([[0.5, 1.0], [1.5, 2.0], [2.5, 0.3]])
ALL_IDS = [gym_id for gym_id in gym.registry if gym_id.startswith("m2td3/")]


def _make_kwargs(gym_id: str) -> dict:
    return {"scenario": SCENARIOS["Hopper-2"]} if gym_id == "m2td3/Uncertain-v0" else {}


def test_every_id_is_in_the_list():
    assert len(ALL_IDS) == len(SCENARIOS) + len(FORCE_SCENARIOS) + 1  # + m2td3/Uncertain-v0


@pytest.mark.parametrize("mode", MODES)
@pytest.mark.parametrize("gym_id", ALL_IDS)
def test_make_vec_works_for_every_registered_id(gym_id, mode):
    envs = gym.make_vec(gym_id, num_envs=2, vectorization_mode=mode, **_make_kwargs(gym_id))
    try:
        single = gym.make(gym_id, **_make_kwargs(gym_id))
        reference = single.unwrapped.uncertainty_set.reference
        obs, info = envs.reset(seed=0)
        assert obs.shape == (2, *single.observation_space.shape)
        np.testing.assert_array_equal(info["omega"], [reference, reference])
        actions = np.zeros((2, *single.action_space.shape), dtype=single.action_space.dtype)
        obs, _, _, _, info = envs.step(actions)
        np.testing.assert_array_equal(info["omega"], [reference, reference])
    finally:
        envs.close()


def _single_env_trace(omega: np.ndarray, seed: int, steps: int) -> list[np.ndarray]:
    """What a vectoriser's sub-env should produce with ω, reset seed and zero actions: the
    observations of ``steps`` vector steps, resetting (without seed) on the step after an
    episode ends (Gymnasium's next-step autoreset)."""
    env = gym.make("m2td3/Hopper-2-v0", max_episode_steps=EPISODE)
    obs, _ = env.reset(seed=seed, options={"omega": omega})
    trace, done = [obs], False
    for _ in range(steps):
        if done:
            obs, _ = env.reset()
            done = False
        else:
            obs, _, terminated, truncated, _ = env.step(np.zeros(3, dtype=np.float32))
            done = terminated or truncated
        trace.append(obs)
    return trace


@pytest.mark.parametrize("mode", MODES)
def test_each_sub_env_runs_its_own_omega_and_autoreset_keeps_it(mode):
    envs = gym.make_vec(
        "m2td3/Hopper-2-v0", num_envs=3, vectorization_mode=mode, max_episode_steps=EPISODE
    )
    steps = 2 * EPISODE + 3  # two autoresets per sub-env
    try:
        obs, info = envs.reset(seed=10, options={"omega": HOPPER_OMEGAS})
        np.testing.assert_array_equal(info["omega"], HOPPER_OMEGAS)
        trace, autoresets = [obs], 0
        for _ in range(steps):
            obs, _, terminated, truncated, info = envs.step(np.zeros((3, 3), dtype=np.float32))
            trace.append(obs)
            np.testing.assert_array_equal(info["omega"], HOPPER_OMEGAS)  # resets included
            autoresets += int(np.sum(terminated | truncated))
        assert autoresets >= 3 * 2
    finally:
        envs.close()
    trace = np.array(trace)
    for i in range(3):
        # sub-env i ran with row i (and seed 10 + i), not with another row
        expected = np.array(_single_env_trace(HOPPER_OMEGAS[i], 10 + i, steps))
        np.testing.assert_array_equal(trace[:, i], expected)
        other = np.array(_single_env_trace(HOPPER_OMEGAS[(i + 1) % 3], 10 + i, steps))
        assert not np.array_equal(trace[:, i], other)


@pytest.mark.parametrize("mode", MODES)
def test_omega_changes_only_where_a_reset_gives_a_new_one(mode):
    envs = gym.make_vec("m2td3/Hopper-2-v0", num_envs=3, vectorization_mode=mode)
    try:
        envs.reset(seed=0, options={"omega": HOPPER_OMEGAS})
        new = np.array([[3.0, 3.0], [0.1, 0.1], [1.0, 1.0]])
        mask = np.array([True, False, True])
        _, info = envs.reset(options={"omega": new, "reset_mask": mask})
        np.testing.assert_array_equal(info["omega"][mask], new[mask])
        _, _, _, _, info = envs.step(np.zeros((3, 3), dtype=np.float32))
        np.testing.assert_array_equal(info["omega"], [[3.0, 3.0], HOPPER_OMEGAS[1], [1.0, 1.0]])
        # one ω of shape (d,) goes to every sub-env
        _, info = envs.reset(options={"omega": [2.0, 0.5]})
        np.testing.assert_array_equal(info["omega"], [[2.0, 0.5]] * 3)
    finally:
        envs.close()


def test_async_workers_started_by_spawn_get_their_rows_too():
    """Spawned (and forkserver) workers rebuild the env from pickles, the default start method
    from Python 3.14 on."""
    envs = gym.make_vec(
        "m2td3/Hopper-2-v0",
        num_envs=2,
        vectorization_mode="async",
        vector_kwargs={"context": "spawn"},
    )
    try:
        _, info = envs.reset(seed=0, options={"omega": HOPPER_OMEGAS[:2]})
        np.testing.assert_array_equal(info["omega"], HOPPER_OMEGAS[:2])
    finally:
        envs.close()


@pytest.mark.parametrize("mode", MODES)
def test_force_envs_hold_each_sub_env_force(mode):
    forces = np.array([[4.0, 0.0], [0.0, -4.0]])
    envs = gym.make_vec(
        "m2td3/HopperAdv-v0", num_envs=2, vectorization_mode=mode, max_episode_steps=EPISODE
    )
    try:
        _, info = envs.reset(seed=0, options={"omega": forces})
        np.testing.assert_array_equal(info["omega"], forces)
        for _ in range(EPISODE + 2):  # through an autoreset
            _, _, _, _, info = envs.step(np.zeros((2, 3), dtype=np.float32))
            np.testing.assert_array_equal(info["omega"], forces)
            np.testing.assert_array_equal(info["force"], forces)
    finally:
        envs.close()


def test_wrong_row_counts_are_one_line_errors():
    envs = gym.make_vec("m2td3/Hopper-2-v0", num_envs=3, vectorization_mode="sync")
    with pytest.raises(
        M2TD3Error, match=r"omega has 2 row\(s\); give one per sub-environment \(3\)"
    ):
        envs.reset(options={"omega": HOPPER_OMEGAS[:2]})
    env = UncertainEnv("Hopper-2")
    with pytest.raises(M2TD3Error, match=r"shape \(3, 2\): one row per sub-environment is for"):
        env.reset(options={"omega": HOPPER_OMEGAS})
    with pytest.raises(M2TD3Error, match=r"shape \(1, 2\)"):  # a plain env takes shape (d,)
        env.reset(options={"omega": HOPPER_OMEGAS[:1]})


@pytest.mark.parametrize("mode", MODES)
def test_random_omega_draws_a_fresh_omega_for_each_sub_env_at_each_reset(mode):
    def run(seed: int) -> np.ndarray:
        envs = gym.make_vec(
            "m2td3/Hopper-2-v0",
            num_envs=3,
            vectorization_mode=mode,
            wrappers=[RandomOmega],
            max_episode_steps=2,
        )
        try:
            _, info = envs.reset(seed=seed)
            omegas = [info["omega"]]
            for _ in range(6):  # three episodes of two steps: an autoreset every third step
                _, _, _, _, info = envs.step(np.zeros((3, 3), dtype=np.float32))
                omegas.append(info["omega"])
            return np.array(omegas)  # (step, sub-env, d)
        finally:
            envs.close()

    omegas = run(seed=3)
    omega_set = SCENARIOS["Hopper-2"].uncertainty_set
    assert np.all((omegas >= omega_set.low) & (omegas <= omega_set.high))
    per_episode = omegas[[0, 3, 6]]  # the ω of each episode: steps 0-2, 3-5 (reset at 3), 6
    np.testing.assert_array_equal(omegas[1:3], omegas[[0, 0]])  # held within the episode
    np.testing.assert_array_equal(omegas[4:6], omegas[[3, 3]])
    assert len({tuple(w) for w in per_episode.reshape(-1, 2)}) == 9  # 3 sub-envs × 3 episodes
    np.testing.assert_array_equal(run(seed=3), omegas)  # reproducible from the reset seed
    assert not np.array_equal(run(seed=4), omegas)


def test_random_omega_uses_an_explicit_omega_and_refuses_force_envs():
    env = RandomOmega(gym.make("m2td3/Hopper-2-v0"), seed=0)
    _, info = env.reset(options={"omega": [1.0, 2.0]})
    np.testing.assert_array_equal(info["omega"], [1.0, 2.0])
    _, drawn = env.reset()
    assert not np.array_equal(drawn["omega"], [1.0, 2.0])
    with pytest.raises(M2TD3Error, match="not an adversarial-force env"):
        RandomOmega(gym.make("m2td3/HopperAdv-v0"))
