"""The ``mjx`` backend's contract (docs/scenarios.md) and the jitted grid evaluation on it.

Agreement with native step by step is tests/test_mjx_agreement.py; here: the one-line errors,
the start states and ω fields (the same as native's, exactly, before anything is compiled), and
a tiny InvertedPendulum-1 grid evaluated by the jitted wave program against the native grid.
"""

from __future__ import annotations

import sys

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

from m2td3.algorithms.networks import Actor
from m2td3.errors import M2TD3Error
from m2td3.evaluation.grid import evaluate_policy
from m2td3.evaluation.mjx_grid import evaluate_policy_mjx
from m2td3.scenarios import OmegaVectorEnv, get_scenario, mjx_backend, native
from m2td3.scenarios.env import UncertainEnv


def one_line_error(call, *match: str) -> str:
    with pytest.raises(M2TD3Error) as caught:
        call()
    message = str(caught.value)
    assert "\n" not in message
    for part in match:
        assert part in message
    return message


def test_a_missing_mujoco_mjx_is_one_line_naming_the_extra(monkeypatch):
    mjx_backend.load_mjx.cache_clear()
    monkeypatch.setitem(sys.modules, "mujoco.mjx", None)  # import mujoco.mjx raises ImportError
    monkeypatch.delattr(mujoco, "mjx", raising=False)
    try:
        one_line_error(lambda: OmegaVectorEnv(2, "Hopper-1", backend="mjx"), "m2td3[mjx]")
    finally:
        monkeypatch.undo()
        mjx_backend.load_mjx.cache_clear()
    assert mjx_backend.mjx_installed()


@pytest.mark.parametrize(
    ("scenario", "why"),
    [
        ("HumanoidStandup-1", "PGS solver"),
        ("Ant-2", "friction pyramids"),
        ("HopperAdv", "force scenario"),
    ],
)
def test_a_scenario_off_mjx_is_one_line_naming_the_families_covered(scenario, why):
    one_line_error(
        lambda: OmegaVectorEnv(2, scenario, backend="mjx"),
        why,
        "HalfCheetah-v5, Hopper-v5, InvertedPendulum-v5, Swimmer-v5, Walker2d-v5",
        "backend='native'",
    )


def test_mjx_is_never_the_default_and_refuses_workers_and_render():
    with OmegaVectorEnv(2, "Hopper-1") as envs:
        assert envs.backend == "native"
    one_line_error(lambda: OmegaVectorEnv(4, "Hopper-1", backend="mjx", workers=2), "workers=1")
    one_line_error(
        lambda: OmegaVectorEnv(1, "Hopper-1", backend="mjx", render_mode="rgb_array"),
        "backend='native'",
    )


@pytest.mark.parametrize("name", ["HalfCheetah-2", "Walker-2"])  # normal and uniform qvel noise
def test_start_states_are_the_native_backends_bit_for_bit(name):
    scenario = get_scenario(name)
    with OmegaVectorEnv(3, scenario, backend="native") as envs:
        base = envs.parts[0].envs[0].base
        starts = native.StartStates.of(scenario.base_env_id, scenario.base_kwargs, base, 3)
        datas = envs.parts[0].dynamics.datas
        # seeded, then unseeded (each generator goes on), then a masked reseed
        for seeds, mask in (([4, 5, 6], None), (None, None), ([9, None, 11], [True, False, True])):
            where = np.ones(3, bool) if mask is None else np.array(mask)
            envs.reset(seed=seeds, options={"reset_mask": where})
            picked = list(np.flatnonzero(where))
            row_seeds = [None if seeds is None else seeds[i] for i in picked]
            qpos, qvel = starts.draw(picked, row_seeds)
            assert np.array_equal(qpos, np.array([datas[i].qpos for i in picked]))
            assert np.array_equal(qvel, np.array([datas[i].qvel for i in picked]))


@pytest.mark.parametrize("name", ["HalfCheetah-3", "Hopper-2"])  # friction of all geoms / floor
def test_omega_fields_are_the_ones_the_scenario_env_writes(name):
    scenario = get_scenario(name)
    u = scenario.uncertainty_set
    omegas = [u.low, None, u.high]
    fields = mjx_backend.fields_of_omegas(scenario, omegas)
    env = UncertainEnv(scenario)
    try:
        for row, omega in enumerate(omegas):
            env.hold_omega("model" if omega is None else omega)
            for field in mjx_backend.OMEGA_FIELDS:
                assert np.array_equal(fields[field][row], getattr(env.model, field)), field
    finally:
        env.close()


def pd_actor() -> tuple[Actor, dict]:
    """A Flax actor holding a hand-set linear controller of InvertedPendulum, ``3·tanh(K·obs)``
    (ReLU pairs carry ±K·obs through the hidden layers): on IP-1's 3-point grid it balances
    the light pole for the whole 1,000 steps and drops the heavier ones at different steps."""
    actor = Actor(1, 3.0, hidden=(2, 2))
    gains = np.array([0.1, 1.5, 0.1, 0.05], np.float32)
    params = jax.tree.map(jnp.zeros_like, actor.init(jax.random.PRNGKey(0), jnp.zeros((1, 4))))
    layers = params["params"]["MLP_0"]
    layers["dense_0"]["kernel"] = jnp.asarray(np.stack([gains, -gains], axis=1))
    layers["dense_1"]["kernel"] = jnp.eye(2)
    layers["dense_2"]["kernel"] = jnp.asarray([[1.0], [-1.0]])
    return actor, params


@pytest.mark.long
def test_the_jitted_grid_agrees_with_the_native_grid_on_inverted_pendulum():
    actor, params = pd_actor()
    forward = jax.jit(actor.apply)

    def act(obs: np.ndarray) -> np.ndarray:
        return np.asarray(forward(params, np.asarray(obs, np.float32)))

    native = evaluate_policy(act, "InvertedPendulum-1", points_per_dim=3, episodes=2, workers=1)
    # 8 episodes in waves of 3: three calls of one compiled program, the last one padded
    mjx = evaluate_policy_mjx(
        actor, params, "InvertedPendulum-1", points_per_dim=3, episodes=2, wave_size=3
    )
    assert mjx.meta == {"backend": "mjx"}
    assert mjx.scenario == native.scenario and np.array_equal(mjx.omegas, native.omegas)
    assert mjx.returns.shape == native.returns.shape == (3, 2)
    assert mjx.reference_returns.shape == native.reference_returns.shape == (2,)
    # The episodes both run to the time limit and end early (tests the ends, not just a sum).
    assert native.lengths.max() == 1000 and native.lengths.min() < 1000
    # IP's reward is 1 a step: the tolerance is exact, unless an episode ends within float32
    # error of the pole's 0.2 rad limit (docs/scenarios.md)
    assert np.array_equal(mjx.lengths, native.lengths)
    assert np.array_equal(mjx.reference_lengths, native.reference_lengths)
    assert np.allclose(mjx.returns, native.returns, rtol=0, atol=1e-3)
    assert (mjx.worst, mjx.average, mjx.reference) == pytest.approx(
        (native.worst, native.average, native.reference), abs=1e-3
    )


def test_bad_settings_of_the_jitted_grid_are_one_line():
    actor, params = pd_actor()
    one_line_error(
        lambda: evaluate_policy_mjx(actor, params, "InvertedPendulum-1", 2, 1, wave_size=0),
        "wave_size",
    )
    one_line_error(lambda: evaluate_policy_mjx(actor, params, "Ant-1", 2, 1), "backend='native'")
