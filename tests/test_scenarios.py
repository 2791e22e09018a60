"""Property tests of every scenario (SPEC §2): registration, effect of each parameter,
nominal equals stock Gymnasium, which model fields are written, env checker, determinism."""

from __future__ import annotations

import ast
import graphlib
import re
import warnings
import xml.etree.ElementTree as ET
from pathlib import Path

import gymnasium as gym
import mujoco
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import m2td3  # noqa: F401  (registers the ids)
import m2td3.scenarios as scenarios_package
from m2td3.errors import M2TD3Error
from m2td3.scenarios import (
    SCENARIOS,
    ForceEnv,
    OmegaEnv,
    Parameter,
    Scenario,
    get_scenario,
    register_scenario,
)
from m2td3.scenarios.env import UncertainEnv
from m2td3.scenarios.models import (
    QUIET_MODEL_FILES,
    explicit_inertia_xml,
    gymnasium_model_file,
    make_base_env,
)

NAMES = list(SCENARIOS)
ROLLOUT_STEPS = 300  # long enough for a fallen Hopper to touch the floor with its body


def _actions(env: gym.Env, steps: int, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    space = env.action_space
    return rng.uniform(space.low, space.high, size=(steps, *space.shape)).astype(space.dtype)


def _rollout(env: UncertainEnv, omega: np.ndarray | None, actions: np.ndarray, seed: int = 3):
    """Observations and rewards of a fixed action sequence, stepping through terminations."""
    options = None if omega is None else {"omega": omega}
    obs, _ = env.reset(seed=seed, options=options)
    observations, rewards = [obs], []
    for action in actions:
        obs, reward, *_ = env.step(action)
        observations.append(obs)
        rewards.append(reward)
    return np.array(observations), np.array(rewards)


def test_all_nineteen_scenarios_are_registered():
    assert len(NAMES) == 19
    for name in NAMES:
        assert f"m2td3/{name}-v0" in gym.registry
        assert gym.spec(f"m2td3/{name}-v0").max_episode_steps == 1000


@pytest.mark.parametrize(
    ("name", "bounds", "base", "budget", "interval"),
    [
        ("Ant-3", [(0.1, 3.0), (0.01, 3.0), (0.01, 3.0)], "Ant-v5", 5_000_000, 250_000),
        ("HalfCheetah-2", [(0.1, 4.0), (0.1, 7.0)], "HalfCheetah-v5", 4_000_000, 200_000),
        ("Hopper-1", [(0.1, 3.0)], "Hopper-v5", 2_000_000, 100_000),
        (
            "HumanoidStandup-3",
            [(0.1, 16.0), (0.1, 5.0), (0.1, 8.0)],
            "HumanoidStandup-v5",
            5_000_000,
            250_000,
        ),
        (
            "InvertedPendulum-2",
            [(1.0, 31.0), (1.0, 11.0)],
            "InvertedPendulum-v5",
            4_000_000,
            200_000,
        ),
        ("Walker-3", [(0.1, 4.0), (0.1, 5.0), (0.1, 6.0)], "Walker2d-v5", 5_000_000, 250_000),
        ("SmallHopper-1", [(0.1, 2.0)], "Hopper-v5", 2_000_000, 100_000),
    ],
)
def test_table_entries(name, bounds, base, budget, interval):
    scenario = get_scenario(name)
    omega = scenario.uncertainty_set
    assert scenario.base_env_id == base
    np.testing.assert_array_equal(omega.low, [b[0] for b in bounds])
    np.testing.assert_array_equal(omega.high, [b[1] for b in bounds])
    assert (scenario.budget_steps, scenario.checkpoint_interval) == (budget, interval)


def test_reference_values_are_read_from_the_model():
    # v5 models differ a few percent from the paper's (Table 4: 0.33, 6.36, 3.53, 8.32, 4.90).
    refs = {name: SCENARIOS[name].uncertainty_set.reference for name in NAMES}
    np.testing.assert_allclose(refs["Ant-3"], [0.3272, 0.0392, 0.0676], atol=1e-4)
    np.testing.assert_allclose(refs["HalfCheetah-3"], [0.4, 6.2502, 1.5435], atol=1e-4)
    np.testing.assert_allclose(refs["Hopper-3"], [1.0, 3.6652, 4.0579], atol=1e-4)
    np.testing.assert_allclose(refs["InvertedPendulum-2"], [5.0186, 10.472], atol=1e-4)
    np.testing.assert_allclose(refs["Walker-1"], [0.7])
    np.testing.assert_allclose(refs["HumanoidStandup-3"], [8.9075, 1.7671, 4.7518], atol=1e-4)


def test_walker_uses_the_pre_v5_model_file():
    env = UncertainEnv("Walker-1")
    model = env.model
    foot = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, "foot_geom")
    left = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, "foot_left_geom")
    assert model.geom_friction[foot, 0] == pytest.approx(0.9)
    assert model.geom_friction[left, 0] == pytest.approx(1.9)


@pytest.mark.parametrize("name", NAMES)
def test_each_parameter_changes_a_rollout(name):
    """Fresh envs, same seed, same actions: moving one parameter from its lower to its upper
    bound (others at the centre of Ω) changes the trajectory."""
    omega_set = SCENARIOS[name].uncertainty_set
    centre = (omega_set.low + omega_set.high) / 2
    actions = _actions(UncertainEnv(name), ROLLOUT_STEPS)
    for j in range(omega_set.dim):
        trajectories = []
        for value in (omega_set.low[j], omega_set.high[j]):
            omega = centre.copy()
            omega[j] = value
            trajectories.append(_rollout(UncertainEnv(name), omega, actions))
        (obs_lo, rew_lo), (obs_hi, rew_hi) = trajectories
        assert not (np.array_equal(obs_lo, obs_hi) and np.array_equal(rew_lo, rew_hi)), (
            f"{name}: parameter {omega_set.names[j]} does not change the rollout"
        )


@pytest.mark.parametrize(
    ("name", "dead_range"), [("Hopper-1", (0.1, 0.85)), ("Walker-1", (0.1, 0.85))]
)
def test_floor_friction_below_the_body_geoms_has_no_effect(name, dead_range):
    """MuJoCo takes the max of the two geoms' frictions; body geoms are at ≥ 0.9, so a floor
    friction below 0.9 changes nothing (faithful to the paper, documented in docs/scenarios.md)."""
    actions = _actions(UncertainEnv(name), ROLLOUT_STEPS)
    lo = _rollout(UncertainEnv(name), np.array([dead_range[0]]), actions)
    hi = _rollout(UncertainEnv(name), np.array([dead_range[1]]), actions)
    np.testing.assert_array_equal(lo[0], hi[0])
    np.testing.assert_array_equal(lo[1], hi[1])


@pytest.mark.parametrize("name", NAMES)
def test_nominal_equals_stock_gymnasium(name):
    scenario = SCENARIOS[name]
    stock = gym.make(scenario.base_env_id, **scenario.base_kwargs)
    ours = gym.make(scenario.gym_id)
    actions = _actions(stock, 100)
    np.testing.assert_array_equal(stock.reset(seed=11)[0], ours.reset(seed=11)[0])
    for action in actions:
        out_stock = stock.step(action)
        out_ours = ours.step(action)
        np.testing.assert_array_equal(out_stock[0], out_ours[0])
        assert out_stock[1:4] == out_ours[1:4]
        if out_stock[2] or out_stock[3]:
            break
    omega_set = scenario.uncertainty_set
    if omega_set.contains(omega_set.reference):
        # Writing the reference explicitly is also a no-op.
        explicit = UncertainEnv(name)
        default = UncertainEnv(name)
        np.testing.assert_array_equal(
            _rollout(explicit, omega_set.reference, actions)[0], _rollout(default, None, actions)[0]
        )


def _model_arrays(model: mujoco.MjModel) -> dict[str, np.ndarray]:
    arrays = {}
    for attr in dir(model):
        if attr.startswith("_"):
            continue
        try:
            value = getattr(model, attr)
        except Exception:  # some attributes are not readable on every model
            continue
        if isinstance(value, np.ndarray) and value.dtype != object:
            arrays[attr] = value.copy()
    return arrays


@pytest.mark.parametrize("name", NAMES)
def test_omega_lands_in_the_intended_fields_only(name):
    env = UncertainEnv(name)
    scenario = SCENARIOS[name]
    before = _model_arrays(env.model)
    omega = scenario.uncertainty_set.sample(np.random.default_rng(0))
    env.set_omega(omega)
    after = _model_arrays(env.model)
    expected_mass = before["body_mass"].copy()
    expected_friction = before["geom_friction"].copy()
    model = env.model
    for parameter, value in zip(scenario.parameters, omega):
        if parameter.kind == "mass":
            body = (
                parameter.target
                if isinstance(parameter.target, int)
                else mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, parameter.target)
            )
            expected_mass[body] = value
        elif parameter.target == "*":
            expected_friction[:, 0] = value
        else:
            geom = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, parameter.target)
            expected_friction[geom, 0] = value
    np.testing.assert_array_equal(after["body_mass"], expected_mass)
    np.testing.assert_array_equal(after["geom_friction"], expected_friction)
    changed = {k for k in before if not np.array_equal(before[k], after[k])}
    assert changed <= {"body_mass", "geom_friction"}
    np.testing.assert_array_equal(env.omega, omega)


def test_friction_targets_follow_the_spec():
    """HalfCheetah writes every geom; Hopper and Walker only the floor; Ant-3 uses body 4."""
    cheetah = UncertainEnv("HalfCheetah-1")
    cheetah.set_omega([2.5])
    assert np.all(cheetah.model.geom_friction[:, 0] == 2.5)
    hopper = UncertainEnv("Hopper-1")
    hopper.set_omega([2.5])
    assert hopper.model.geom_friction[0, 0] == 2.5
    assert np.all(hopper.model.geom_friction[1:, 0] != 2.5)
    ant = UncertainEnv("Ant-3")
    ant.set_omega([1.0, 2.0, 2.5])
    assert ant.model.body_mass[4] == 2.5 and ant.model.body_mass[2] == 2.0


@pytest.mark.parametrize("name", NAMES)
def test_gymnasium_env_checker_passes(name):
    env = gym.make(f"m2td3/{name}-v0")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        check_env(env.unwrapped, skip_render_check=True)


@pytest.mark.parametrize("name", ["Hopper-2", "Ant-1", "InvertedPendulum-2"])
def test_reset_with_seed_is_deterministic_and_reports_omega(name):
    env = gym.make(f"m2td3/{name}-v0")
    omega = SCENARIOS[name].uncertainty_set.sample(np.random.default_rng(5))
    obs_a, info_a = env.reset(seed=7, options={"omega": omega})
    env.step(env.action_space.sample())
    obs_b, info_b = env.reset(seed=7)
    np.testing.assert_array_equal(obs_a, obs_b)
    np.testing.assert_array_equal(info_a["omega"], omega)
    np.testing.assert_array_equal(info_b["omega"], omega)  # ω persists until changed
    _, _, _, _, info = env.step(env.action_space.sample())
    np.testing.assert_array_equal(info["omega"], omega)
    np.testing.assert_array_equal(env.unwrapped.omega, omega)


def test_bad_omega_inputs_give_one_line_errors():
    env = UncertainEnv("Hopper-2")
    cases = {
        "must be a vector of 2 number(s) (world friction, torso mass), got shape (1,)": [1.0],
        "outside [0.1, 3]": [5.0, 1.0],
        "must be finite": [float("nan"), 1.0],
        "must be finite, got": [1.0, float("inf")],
        "must be a vector of 2 number(s) (world friction, torso mass), got 'abc'": "abc",
    }
    for fragment, omega in cases.items():
        with pytest.raises(M2TD3Error, match=re.escape(fragment)) as info:
            env.set_omega(omega)
        assert "\n" not in str(info.value)
    with pytest.raises(M2TD3Error, match="outside"):
        env.reset(options={"omega": [0.0, 1.0]})


def test_unknown_scenario_and_unknown_model_names():
    with pytest.raises(M2TD3Error, match="unknown scenario 'Hopper-9'; choose one of: Ant-1"):
        get_scenario("Hopper-9")
    bad_body = Scenario("BadBody", "Hopper-v5", (Parameter("shin mass", "mass", "shin", 0.1, 1.0),))
    with pytest.raises(M2TD3Error, match="no body named 'shin'; bodies: torso, thigh, leg, foot"):
        UncertainEnv(bad_body)
    bad_geom = Scenario(
        "BadGeom", "InvertedPendulum-v5", (Parameter("f", "friction", "floor", 0.1, 1),)
    )
    with pytest.raises(M2TD3Error, match=r"no geom named 'floor'.*rail"):
        UncertainEnv(bad_geom)
    with pytest.raises(M2TD3Error, match="low < high"):
        Parameter("x", "mass", "torso", 2.0, 1.0)
    with pytest.raises(M2TD3Error, match="allowed: 'mass', 'friction'"):
        Parameter("x", "damping", "torso", 0.1, 1.0)  # type: ignore[arg-type]


def test_user_defined_uncertainty_set_without_editing_the_package():
    scenario = Scenario(
        "HopperLegFoot",
        "Hopper-v5",
        (
            Parameter("leg mass", "mass", "leg", 1.0, 5.0),
            Parameter("foot friction", "friction", "foot_geom", 0.5, 3.0),
        ),
    )
    env = gym.make("m2td3/Uncertain-v0", scenario=scenario)
    _, info = env.reset(seed=0, options={"omega": [4.0, 1.5]})
    np.testing.assert_array_equal(info["omega"], [4.0, 1.5])
    assert env.unwrapped.model.body_mass[3] == 4.0
    np.testing.assert_allclose(env.unwrapped.uncertainty_set.reference, [2.7814, 2.0], atol=1e-4)
    gym_id = register_scenario(scenario)
    assert gym.make(gym_id).unwrapped.uncertainty_set.dim == 2


def _compiled_numbers(model: mujoco.MjModel) -> dict[str, np.ndarray]:
    """Every numeric array of the model, its options and its statistics."""
    numbers = _model_arrays(model)
    for group in ("opt", "stat"):
        owner = getattr(model, group)
        for attr in dir(owner):
            value = getattr(owner, attr)
            if not attr.startswith("_") and isinstance(value, (int, float, np.ndarray)):
                numbers[f"{group}.{attr}"] = np.asarray(value).copy()
    return numbers


def test_shipped_half_cheetah_compiles_bit_identical_to_gymnasiums():
    """The model loaded for every HalfCheetah scenario has no settotalmass attribute, yet every
    compiled number (masses, inertias, frames, derived constants) equals the stock model's."""
    stock = mujoco.MjModel.from_xml_path(str(gymnasium_model_file("half_cheetah.xml")))
    shipped = mujoco.MjModel.from_xml_path(str(QUIET_MODEL_FILES["HalfCheetah-v5"]))
    compiler = ET.parse(QUIET_MODEL_FILES["HalfCheetah-v5"]).getroot().find("compiler")
    assert "settotalmass" not in compiler.attrib
    ours = UncertainEnv("HalfCheetah-3").model
    stock_numbers = _compiled_numbers(stock)
    assert {"body_mass", "body_inertia", "body_iquat", "opt.timestep", "stat.meanmass"} <= set(
        stock_numbers
    )
    assert stock.body_mass.sum() == pytest.approx(14.0)  # what settotalmass="14" asked for
    for model in (shipped, ours):
        numbers = _compiled_numbers(model)
        assert numbers.keys() == stock_numbers.keys()
        for name, value in stock_numbers.items():
            np.testing.assert_array_equal(numbers[name], value, err_msg=name)
            assert numbers[name].dtype == value.dtype, name


def test_shipped_half_cheetah_is_regenerated_from_the_installed_gymnasium_file():
    stock = gymnasium_model_file("half_cheetah.xml")
    assert explicit_inertia_xml(stock) == QUIET_MODEL_FILES["HalfCheetah-v5"].read_text()


def test_half_cheetah_scenarios_load_without_the_deprecation_warning(capfd):
    mujoco.MjModel.from_xml_path(str(gymnasium_model_file("half_cheetah.xml")))
    assert "settotalmass" in "".join(capfd.readouterr())  # the warning this test looks for
    UncertainEnv("HalfCheetah-3")
    gym.make("m2td3/SmallHalfCheetah-1-v0").reset(seed=0)
    ForceEnv("HalfCheetahAdv")
    out, err = capfd.readouterr()
    assert "settotalmass" not in out + err
    assert "WARNING" not in out + err
    # a model file the user names is loaded as given
    stock = str(gymnasium_model_file("half_cheetah.xml"))
    assert make_base_env("HalfCheetah-v5", xml_file=stock).unwrapped.fullpath == stock


def test_scenario_modules_import_each_other_without_a_cycle():
    """Module-level and function-level imports between the modules of m2td3.scenarios form no
    cycle (catalog and env once imported each other)."""
    package = Path(scenarios_package.__file__).parent
    graph = {}
    for path in package.glob("*.py"):
        if path.stem == "__init__":
            continue
        imported = set()
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.ImportFrom) and node.module:
                names = [node.module]
            elif isinstance(node, ast.Import):
                names = [alias.name for alias in node.names]
            else:
                continue
            for name in names:
                if name.startswith("m2td3.scenarios."):
                    imported.add(name.removeprefix("m2td3.scenarios.").split(".")[0])
        graph[path.stem] = imported
    assert {"catalog", "env", "force", "model_fields"} <= graph.keys()
    assert "model_fields" in graph["catalog"] and "model_fields" in graph["env"]
    tuple(graphlib.TopologicalSorter(graph).static_order())  # raises CycleError on a cycle


def test_both_env_kinds_share_the_omega_env_protocol():
    for env, omega in ((UncertainEnv("Hopper-2"), [2.0, 1.0]), (ForceEnv("HopperAdv"), [1.0, 0])):
        assert isinstance(env, OmegaEnv)
        assert env.uncertainty_set.dim == 2
        env.set_omega(omega)
        np.testing.assert_array_equal(env.omega, omega)
        _, _, _, _, info = env.step(np.zeros(3))
        np.testing.assert_array_equal(info["omega"], omega)
    with pytest.raises(M2TD3Error, match="HopperAdv is an adversarial-force scenario"):
        UncertainEnv("HopperAdv")
