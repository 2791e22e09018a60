"""Vector environments: every id's own ``OmegaVectorEnv`` from ``gymnasium.make_vec(id, n)``
(one ω per sub-env, masked resets, per-step ω, the native backend bit for bit against the
gymnasium one, worker processes, user scenarios), Gymnasium's sync/async vectorisers with one ω,
and domain randomisation as a wrapper."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.vector import AutoresetMode

import m2td3  # noqa: F401  (registers the ids)
from m2td3.errors import M2TD3Error
from m2td3.scenarios import (
    FORCE_SCENARIOS,
    SCENARIOS,
    OmegaVectorEnv,
    Parameter,
    RandomOmega,
    Scenario,
)
from m2td3.scenarios.backends import exact_backends
from m2td3.scenarios.env import UncertainEnv

MODES = ["sync", "async"]  # Gymnasium's own vectorisers
EPISODE = 5  # a short time limit, so autoresets happen within a few steps
#: Hopper-2's Ω is [0.1, 3] (floor friction) × [0.1, 3] (torso mass); one row per sub-env.
HOPPER_OMEGAS = np.array([[0.5, 1.0], [1.5, 2.0], [2.5, 0.3]])
ALL_IDS = [gym_id for gym_id in gym.registry if gym_id.startswith("m2td3/")]
SCENARIO_IDS = [s.gym_id for s in [*SCENARIOS.values(), *FORCE_SCENARIOS.values()]]


def _make_kwargs(gym_id: str) -> dict:
    return {"scenario": SCENARIOS["Hopper-2"]} if gym_id == "m2td3/Uncertain-v0" else {}


def test_every_id_is_in_the_list():
    # A user scenario registered earlier in this process (tests/test_user_scenarios.py, in the
    # same xdist worker) has an id of its own: every other id is ours.
    from m2td3.scenarios.catalog import USER_SCENARIOS

    ours = [i for i in ALL_IDS if i not in {s.gym_id for s in USER_SCENARIOS.values()}]
    assert len(ours) == len(SCENARIOS) + len(FORCE_SCENARIOS) + 1  # + m2td3/Uncertain-v0


@pytest.mark.parametrize("mode", [None, *MODES])  # None: the id's vector entry point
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


def test_make_vec_returns_the_scenarios_vector_env_with_autoreset_disabled():
    envs = gym.make_vec("m2td3/Hopper-2-v0", 3)
    try:
        assert isinstance(envs, OmegaVectorEnv)
        assert envs.metadata["autoreset_mode"] is AutoresetMode.DISABLED
        assert envs.backend == "native" and envs.num_envs == 3
        assert envs.single_action_space.shape == (3,) and envs.action_space.shape == (3, 3)
    finally:
        envs.close()
    with gym.make_vec("m2td3/Hopper-2-v0", 2, backend="gymnasium") as envs:
        assert envs.backend == "gymnasium"


def _single_env_trace(omega: np.ndarray, seed: int, steps: int) -> list[np.ndarray]:
    """What a sub-env should produce with ω, reset seed and zero actions: the observations of
    ``steps`` steps, resetting (without seed) when an episode ends."""
    env = gym.make("m2td3/Hopper-2-v0", max_episode_steps=EPISODE)
    obs, _ = env.reset(seed=seed, options={"omega": omega})
    trace = [obs]
    for _ in range(steps):
        obs, _, terminated, truncated, _ = env.step(np.zeros(3, dtype=np.float32))
        trace.append(obs)
        if terminated or truncated:
            obs, _ = env.reset()
            trace[-1] = obs
    return trace


@pytest.mark.parametrize("backend", exact_backends())
def test_each_sub_env_runs_its_own_omega_through_masked_resets(backend):
    envs = gym.make_vec("m2td3/Hopper-2-v0", 3, backend=backend, max_episode_steps=EPISODE)
    steps = 2 * EPISODE + 3  # two resets per sub-env
    try:
        obs, info = envs.reset(seed=10, options={"omega": HOPPER_OMEGAS})
        np.testing.assert_array_equal(info["omega"], HOPPER_OMEGAS)
        trace, resets = [obs], 0
        for _ in range(steps):
            obs, _, terminated, truncated, info = envs.step(np.zeros((3, 3), dtype=np.float32))
            np.testing.assert_array_equal(info["omega"], HOPPER_OMEGAS)
            done = terminated | truncated
            if done.any():  # autoreset is disabled: the caller resets what ended
                obs, info = envs.reset(options={"reset_mask": done})
                np.testing.assert_array_equal(info["omega"], HOPPER_OMEGAS)  # ω kept
            trace.append(obs)
            resets += int(done.sum())
        assert resets >= 3 * 2
    finally:
        envs.close()
    trace = np.array(trace)
    for i in range(3):
        # sub-env i ran with row i (and seed 10 + i), not with another row
        expected = np.array(_single_env_trace(HOPPER_OMEGAS[i], 10 + i, steps))
        np.testing.assert_array_equal(trace[:, i], expected)
        other = np.array(_single_env_trace(HOPPER_OMEGAS[(i + 1) % 3], 10 + i, steps))
        assert not np.array_equal(trace[:, i], other)


def test_an_ended_sub_env_is_not_stepped_until_reset():
    envs = gym.make_vec("m2td3/Hopper-2-v0", 2, max_episode_steps=2)
    try:
        envs.reset(seed=0)
        for _ in range(2):
            obs, _, _, truncated, info = envs.step(np.zeros((2, 3), np.float32))
        assert truncated.all() and info["stepped"].all()
        again, rewards, terminated, truncated, info = envs.step(np.ones((2, 3), np.float32))
        np.testing.assert_array_equal(again, obs)  # frozen: the final observation, kept
        assert not info["stepped"].any() and not (rewards.any() or terminated.any())
        envs.reset(options={"reset_mask": np.array([True, False])})
        _, _, _, _, info = envs.step(np.zeros((2, 3), np.float32))
        np.testing.assert_array_equal(info["stepped"], [True, False])
    finally:
        envs.close()


def test_omega_changes_only_where_a_reset_gives_a_new_one():
    envs = gym.make_vec("m2td3/Hopper-2-v0", num_envs=3)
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
        # back to the model file's own value (the reference), here for sub-env 1 only
        model = np.array([False, True, False])
        _, info = envs.reset(options={"model_omega": model, "reset_mask": model})
        reference = SCENARIOS["Hopper-2"].uncertainty_set.reference
        np.testing.assert_array_equal(info["omega"], [[2.0, 0.5], reference, [2.0, 0.5]])
    finally:
        envs.close()


def test_per_step_omega_and_force_pushes():
    with gym.make_vec("m2td3/Hopper-2-v0", 2) as envs:
        envs.reset(seed=0)
        envs.set_omega(HOPPER_OMEGAS[:2], np.array([False, True]))
        _, _, _, _, info = envs.step(np.zeros((2, 3), np.float32))
        reference = SCENARIOS["Hopper-2"].uncertainty_set.reference
        np.testing.assert_array_equal(info["omega"], [reference, HOPPER_OMEGAS[1]])
    with gym.make_vec("m2td3/HopperAdv-v0", 2) as envs:
        envs.reset(seed=0, options={"omega": [[1.0, 0.0], [0.0, 1.0]]})
        envs.set_omega([[5.0, 5.0], [-5.0, -5.0]])  # the next step's push only
        _, _, _, _, info = envs.step(np.zeros((2, 3), np.float32))
        np.testing.assert_array_equal(info["omega"], [[5.0, 5.0], [-5.0, -5.0]])
        _, _, _, _, info = envs.step(np.zeros((2, 3), np.float32))
        np.testing.assert_array_equal(info["omega"], [[1.0, 0.0], [0.0, 1.0]])  # held again


@pytest.mark.parametrize("mode", MODES)
def test_gymnasiums_vectorisers_refuse_one_omega_row_per_sub_env(mode):
    envs = gym.make_vec("m2td3/Hopper-2-v0", num_envs=2, vectorization_mode=mode)
    try:
        with pytest.raises(Exception, match=r"make_vec\(id, num_envs\)"):
            envs.reset(options={"omega": HOPPER_OMEGAS[:2]})
    finally:
        envs.close()
    envs = gym.make_vec("m2td3/Hopper-2-v0", num_envs=2, vectorization_mode=mode)
    try:  # one ω for every sub-env works in Gymnasium's vectorisers
        _, info = envs.reset(seed=0, options={"omega": [1.0, 2.0]})
        np.testing.assert_array_equal(info["omega"], [[1.0, 2.0]] * 2)
    finally:
        envs.close()


def test_force_envs_hold_each_sub_env_force():
    forces = np.array([[4.0, 0.0], [0.0, -4.0]])
    envs = gym.make_vec("m2td3/HopperAdv-v0", num_envs=2, max_episode_steps=EPISODE)
    try:
        _, info = envs.reset(seed=0, options={"omega": forces})
        np.testing.assert_array_equal(info["omega"], forces)
        for _ in range(EPISODE + 2):  # through a reset
            _, _, terminated, truncated, info = envs.step(np.zeros((2, 3), dtype=np.float32))
            np.testing.assert_array_equal(info["omega"], forces)
            np.testing.assert_array_equal(info["force"], forces)
            envs.reset(options={"reset_mask": terminated | truncated})
    finally:
        envs.close()


def test_bad_input_is_a_one_line_error():
    envs = gym.make_vec("m2td3/Hopper-2-v0", num_envs=3)
    cases = {
        r"omega must have shape \(3, 2\) \(one row per sub-environment\) or \(2,\)": {
            "omega": HOPPER_OMEGAS[:2]
        },
        r"unknown reset option\(s\) 'omgea'": {"omgea": HOPPER_OMEGAS},
        r"reset_mask must be a boolean array of shape \(3,\)": {"reset_mask": [1, 0, 1]},
        r"outside \[0.1, 3\]": {"omega": [9.0, 1.0]},
    }
    try:
        for message, options in cases.items():
            with pytest.raises(M2TD3Error, match=message) as error:
                envs.reset(options=options)
            assert "\n" not in str(error.value)
        with pytest.raises(M2TD3Error, match=r"actions must have shape \(3, 3\)"):
            envs.step(np.zeros((2, 3)))
    finally:
        envs.close()
    with pytest.raises(M2TD3Error, match=r"backend must be one of native, gymnasium, mjx"):
        gym.make_vec("m2td3/Hopper-2-v0", 2, backend="warp")
    env = UncertainEnv("Hopper-2")
    with pytest.raises(M2TD3Error, match=r"shape \(3, 2\): one row per sub-environment is for"):
        env.reset(options={"omega": HOPPER_OMEGAS})
    with pytest.raises(M2TD3Error, match=r"shape \(1, 2\)"):  # a plain env takes shape (d,)
        env.reset(options={"omega": HOPPER_OMEGAS[:1]})
    with pytest.raises(M2TD3Error, match=r"unknown reset option\(s\) 'omgea'"):
        env.reset(options={"omgea": [1.0, 1.0]})


# -- the native backend against the gymnasium one ------------------------------------------------
def _bit_trace(gym_id: str, backend: str, workers: int = 1, steps: int = 240) -> list:
    """Observations, rewards and flags of random (partly out-of-range) actions at both bounds
    of Ω, the reference and random interior points, with masked resets to new ω in between."""
    n = 4
    envs = gym.make_vec(gym_id, n, backend=backend, workers=workers, max_episode_steps=60)
    rng = np.random.default_rng(0)
    omega = envs.uncertainty_set
    try:
        first = np.stack(
            [omega.low, omega.high, omega.reference, rng.uniform(omega.low, omega.high)]
        )
        inside = np.all((first >= omega.low) & (first <= omega.high), axis=1)
        trace = [envs.reset(seed=7, options={"omega": first, "model_omega": ~inside})[0]]
        low, high = envs.single_action_space.low, envs.single_action_space.high
        for t in range(steps):
            action = rng.uniform(1.5 * low, 1.5 * high, size=(n, len(low))).astype(np.float32)
            obs, rewards, terminated, truncated, info = envs.step(action)
            trace += [obs, rewards, terminated, truncated, info["omega"]]
            done = terminated | truncated
            if done.any() or t % 50 == 49:
                done = done | (np.arange(n) == t % n)
                new = rng.uniform(omega.low, omega.high, size=(n, omega.dim))
                trace.append(envs.reset(options={"omega": new, "reset_mask": done})[0])
        return trace
    finally:
        envs.close()


@pytest.mark.parametrize("gym_id", SCENARIO_IDS)
def test_native_backend_is_bit_identical_to_gymnasium(gym_id):
    reference = _bit_trace(gym_id, "gymnasium")
    native = _bit_trace(gym_id, "native")
    assert len(native) == len(reference)
    for a, b in zip(native, reference):
        assert a.dtype == b.dtype or a.dtype.kind == b.dtype.kind == "f"
        np.testing.assert_array_equal(a, b)


def test_worker_processes_give_the_same_bits():
    np.testing.assert_array_equal(
        np.concatenate([np.ravel(x) for x in _bit_trace("m2td3/Walker-2-v0", "native", 2, 120)]),
        np.concatenate([np.ravel(x) for x in _bit_trace("m2td3/Walker-2-v0", "native", 1, 120)]),
    )


def test_a_user_built_scenario_runs_in_worker_processes():
    """An unregistered Scenario travels to the workers as JSON (they know no such id)."""
    scenario = Scenario(
        "MyHopper",
        "Hopper-v5",
        (Parameter("foot mass", "mass", "foot", 1.0, 8.0),),
    )
    assert scenario.gym_id not in gym.registry
    rows = np.array([[1.0], [8.0], [4.0]])
    results = []
    for workers in (1, 3):
        envs = OmegaVectorEnv(3, scenario, workers=workers)
        try:
            envs.reset(seed=1, options={"omega": rows})
            obs, rewards, *_ = envs.step(np.full((3, 3), 0.5, np.float32))
            results.append((obs, rewards))
        finally:
            envs.close()
    np.testing.assert_array_equal(results[0][0], results[1][0])
    assert len(set(results[0][1])) == 3  # each sub-env its own foot mass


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
