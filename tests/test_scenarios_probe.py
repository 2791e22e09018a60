"""Issue 34's probe cases on the scenario package (10-14, 18, 26), each as the issue states it:
the vector env against the single env, user scenarios and their registration, parameter bounds.
"""

from __future__ import annotations

import json

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.error import ResetNeeded

import m2td3  # noqa: F401  (registers the ids)
from m2td3.errors import M2TD3Error
from m2td3.scenarios import (
    SCENARIOS,
    OmegaVectorEnv,
    Parameter,
    Scenario,
    UncertainEnv,
    register_scenario,
)
from m2td3.scenarios.backends import exact_backends
from m2td3.scenarios.vector import scenario_to_json

HOPPER_ACTIONS = np.zeros((4, 3), np.float32)


def _one_line_error(call, *needles: str) -> str:
    """Run ``call``; it must raise a one-line M2TD3Error containing every needle."""
    with pytest.raises(M2TD3Error) as error:
        call()
    message = str(error.value)
    assert "\n" not in message, message
    for needle in needles:
        assert needle in message, message
    return message


@pytest.fixture(scope="module")
def hopper_vec():
    envs = gym.make_vec("m2td3/Hopper-2-v0", 4)
    yield envs
    envs.close()


@pytest.fixture(scope="module")
def hopper():
    env = gym.make("m2td3/Hopper-2-v0")
    yield env
    env.close()


# -- 10: a step before any reset ------------------------------------------------------------------
@pytest.mark.parametrize("backend", exact_backends())
def test_10_vector_step_before_any_reset_raises_reset_needed_as_the_single_env(backend):
    envs = gym.make_vec("m2td3/Hopper-2-v0", 4, backend=backend)
    fresh = gym.make("m2td3/Hopper-2-v0")  # Gymnasium's OrderEnforcing
    try:
        with pytest.raises(ResetNeeded) as single_error:
            fresh.step(np.zeros(3, np.float32))
        with pytest.raises(ResetNeeded) as vector_error:
            envs.step(HOPPER_ACTIONS)
        assert str(vector_error.value) == str(single_error.value)
        # Once reset, a sub-env that was never reset is one whose episode ended (documented,
        # and what the evaluation's last wave relies on): not stepped, no error.
        envs.reset(seed=0, options={"reset_mask": np.arange(4) < 2})
        _, rewards, _, _, info = envs.step(HOPPER_ACTIONS)
        assert info["stepped"].tolist() == [True, True, False, False]
        assert rewards[2] == rewards[3] == 0.0
    finally:
        envs.close()
        fresh.close()


def test_10_a_reset_that_resets_nothing_does_not_count_and_render_is_enforced_too():
    envs = OmegaVectorEnv(2, "InvertedPendulum-1", render_mode="rgb_array")
    try:
        with pytest.raises(ResetNeeded, match=r"env\.render\(\) before calling env\.reset\(\)"):
            envs.render()
        envs.reset(options={"reset_mask": np.zeros(2, bool)})
        with pytest.raises(ResetNeeded):
            envs.step(np.zeros((2, 1), np.float32))
    finally:
        envs.close()


# -- 11: one ω validation for the single and the vector env ---------------------------------------
@pytest.mark.parametrize(
    "omega",
    [
        [True, 2.0],
        ["0.5", "2.0"],
        np.array([1, 0], bool),
        [None, 2.0],
        [[0.5, 2.0], [1.0]],  # ragged
        [1.0 + 0j, 2.0],
    ],
    ids=["bool", "strings", "bool-array", "none", "ragged", "complex"],
)
def test_11_what_the_single_env_refuses_the_vector_env_refuses(omega, hopper, hopper_vec):
    single = _one_line_error(lambda: hopper.reset(seed=0, options={"omega": omega}), "omega")
    assert "must be a vector of 2 number(s)" in single
    _one_line_error(
        lambda: hopper_vec.reset(seed=0, options={"omega": omega}),
        "omega must have shape (4, 2) (one row per sub-environment) or (2,)",
    )
    _one_line_error(lambda: hopper_vec.unwrapped.set_omega(omega), "omega must have shape")
    rows = [omega] * 4 if np.ndim(np.asarray(omega, dtype=object)) == 1 else None
    if rows is not None:  # the same bad row, once per sub-env
        _one_line_error(lambda: hopper_vec.reset(options={"omega": rows}), "of numbers")


def test_11_a_bad_row_of_a_sub_env_reset_to_the_model_value_is_still_refused(hopper_vec):
    """Rows of model_omega sub-envs are not used (they may lie outside Ω, as the reference
    does), but they are not a back door for booleans either."""
    rows = [[True, 2.0], [0.5, 2.0], [0.5, 2.0], [0.5, 2.0]]
    model = np.arange(4) == 0
    _one_line_error(
        lambda: hopper_vec.reset(options={"omega": rows, "model_omega": model}), "of numbers"
    )
    outside = [[9.0, 9.0], [0.5, 2.0], [0.5, 2.0], [0.5, 2.0]]
    _, info = hopper_vec.reset(options={"omega": outside, "model_omega": model})
    np.testing.assert_array_equal(info["omega"][1:], [[0.5, 2.0]] * 3)


def test_11_what_the_single_env_accepts_the_vector_env_accepts_bit_for_bit(hopper, hopper_vec):
    for omega in ([1, 2], (0.5, 2.5), np.array([0.7, 1.3], np.float32), [np.int64(1), 2.0]):
        _, single = hopper.reset(seed=0, options={"omega": omega})
        _, vector = hopper_vec.reset(seed=0, options={"omega": omega})
        for row in vector["omega"]:
            np.testing.assert_array_equal(row, single["omega"])
            assert row.dtype == np.float64


# -- 12, 13: registration -------------------------------------------------------------------------
def _leg_scenario(name: str, high: float = 5.0) -> Scenario:
    return Scenario(name, "Hopper-v5", (Parameter("leg mass", "mass", "leg", 1.0, high),))


@pytest.mark.parametrize("name", ["Hopper-2", "HopperAdv", "Uncertain"])
def test_12_a_built_in_scenarios_name_is_refused(name):
    _one_line_error(
        lambda: register_scenario(_leg_scenario(name)),
        f"scenario name {name!r} is a built-in scenario's",
        "needs a name of its own",
    )
    if name == "Hopper-2":  # gym.make still builds the built-in scenario
        env = gym.make("m2td3/Hopper-2-v0")
        assert env.unwrapped.scenario == SCENARIOS["Hopper-2"]
        assert env.unwrapped.uncertainty_set.names == ("world friction", "torso mass")
        env.close()


def test_12_the_built_in_scenario_itself_registers_as_before():
    assert register_scenario(SCENARIOS["Hopper-2"]) == "m2td3/Hopper-2-v0"


def test_13_a_different_scenario_under_a_registered_name_is_refused():
    first = _leg_scenario("MyHop")
    gym_id = register_scenario(first)
    assert gym_id == "m2td3/MyHop-v0"
    assert register_scenario(_leg_scenario("MyHop")) == gym_id  # identical again: fine
    _one_line_error(
        lambda: register_scenario(_leg_scenario("MyHop", high=6.0)),
        "m2td3/MyHop-v0 is already registered with a different scenario named 'MyHop'",
        "register this one under another name",
    )
    env = gym.make(gym_id)
    assert env.unwrapped.scenario == first
    np.testing.assert_array_equal(env.unwrapped.uncertainty_set.high, [5.0])
    env.close()


# -- 14: two parameters on one model field --------------------------------------------------------
@pytest.mark.parametrize(
    "parameters, fragment",
    [
        (
            (Parameter("leg mass", "mass", "leg", 1, 5), Parameter("leg 2", "mass", "leg", 1, 5)),
            "'leg mass' and 'leg 2' both write the mass of body 'leg'",
        ),
        (  # the same body by name and by index (leg is body 3)
            (Parameter("a", "mass", "leg", 1, 5), Parameter("b", "mass", 3, 1, 5)),
            "'a' and 'b' both write the mass of body 'leg'",
        ),
        (  # every geom, the floor among them
            (Parameter("a", "friction", "*", 1, 5), Parameter("b", "friction", "floor", 1, 5)),
            "'a' and 'b' both write the friction of geom 'floor'",
        ),
    ],
    ids=["same-name", "name-and-index", "all-geoms-and-floor"],
)
def test_14_two_parameters_on_one_model_field_are_refused(parameters, fragment):
    scenario = Scenario("ProbeSharedField", "Hopper-v5", parameters)
    rule = "each model field may be uncertain in one parameter only"
    _one_line_error(lambda: UncertainEnv(scenario), fragment, rule)
    _one_line_error(lambda: gym.make("m2td3/Uncertain-v0", scenario=scenario), fragment)
    _one_line_error(lambda: OmegaVectorEnv(2, scenario), fragment)
    _one_line_error(lambda: register_scenario(scenario), fragment)  # at registration already
    assert scenario.gym_id not in gym.registry


def test_14_distinct_fields_still_work():
    scenario = Scenario(
        "ProbeDistinctFields",
        "Hopper-v5",
        (Parameter("leg mass", "mass", "leg", 1, 5), Parameter("foot", "friction", "floor", 1, 5)),
    )
    assert UncertainEnv(scenario).uncertainty_set.dim == 2


# -- 18: a parameter's bounds ---------------------------------------------------------------------
@pytest.mark.parametrize(
    "low, high, bound",
    [("1", "2", "low"), (None, 2.0, "low"), ([1], 2.0, "low"), (1.0, True, "high")],
)
def test_18_bounds_that_are_not_numbers_are_one_line(low, high, bound):
    _one_line_error(
        lambda: Parameter("leg mass", "mass", "leg", low, high),
        f"parameter 'leg mass': {bound} must be a real number (an int or a float",
    )


def test_18_int_and_numpy_bounds_are_stored_as_floats_and_travel_as_json():
    parameter = Parameter("leg mass", "mass", "leg", np.int64(1), np.float32(2.5))
    assert (parameter.low, parameter.high) == (1.0, 2.5)
    assert type(parameter.low) is float and type(parameter.high) is float
    json.dumps(scenario_to_json(Scenario("ProbeNumpyBounds", "Hopper-v5", (parameter,))))
    assert Parameter("leg mass", "mass", "leg", 1, 2) == Parameter(
        "leg mass", "mass", "leg", 1.0, 2.0
    )


# -- 26: the vector env's seed --------------------------------------------------------------------
@pytest.mark.parametrize(
    "seed",
    [1.5, [1.5, 1.5, 1.5, 1.5], "abcd", True, -1, [0, 1, 2], [0, 1, 2, -3], {"a": 1}, 2.0],
)
def test_26_a_seed_that_is_not_an_int_a_list_of_ints_or_none_is_one_line(seed, hopper_vec):
    _one_line_error(
        lambda: hopper_vec.reset(seed=seed),
        "seed must be a non-negative int (sub-env i gets seed + i), a list of 4",
        "or None, got",
    )


def test_26_ints_lists_of_ints_and_none_are_seeds(hopper_vec):
    by_int, _ = hopper_vec.reset(seed=3)
    for seeds in ([3, 4, 5, 6], np.arange(3, 7), range(3, 7), (3, 4, 5, np.int64(6))):
        np.testing.assert_array_equal(hopper_vec.reset(seed=seeds)[0], by_int)
    mixed, _ = hopper_vec.reset(seed=[3, None, 5, None])
    np.testing.assert_array_equal(mixed[[0, 2]], by_int[[0, 2]])
    hopper_vec.reset(seed=None)
