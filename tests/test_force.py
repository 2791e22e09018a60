"""The adversarial external-force setting (seed Appendix J)."""

from __future__ import annotations

import subprocess
import sys

import gymnasium as gym
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import SPEC_1D, linear_critic, make_batch

from m2td3.algorithms import EnvSpec, Hyperparameters, make_algorithm
from m2td3.algorithms.adversarial import adversary_learner, delayed_update, init_adversary
from m2td3.algorithms.omega_maps import action_to_omega
from m2td3.algorithms.td3 import init_networks, initial_state, make_learner, policy, q1
from m2td3.errors import M2TD3Error
from m2td3.evaluation.adversarial import worst_of
from m2td3.run_folder import ReportFolder, RunFolder, read_json
from m2td3.scenarios import FORCE_SCENARIOS
from m2td3.scenarios.force import ForceEnv

NAMES = list(FORCE_SCENARIOS)


def _rollout(env, forces, actions, raw_component=None):
    obs, _ = env.reset(seed=4)
    trace = [obs]
    for action, force in zip(actions, forces):
        if raw_component is not None:  # write a component the env does not expose
            env.data.xfrc_applied[env.body, raw_component] = 5.0
        elif force is not None:
            env.set_force(force)
        trace.append(env.step(action)[0])
    return np.array(trace)


@pytest.mark.parametrize("name", NAMES)
def test_each_force_component_changes_a_rollout_and_dead_ones_are_not_exposed(name):
    env = ForceEnv(name)
    k = env.scenario.dim
    assert k == 2 and env.force_space.shape == (2,)
    actions = np.random.default_rng(0).uniform(-1, 1, (60, *env.action_space.shape))
    calm = _rollout(ForceEnv(name), [None] * 60, actions)
    for j in range(k):
        force = np.zeros(k)
        force[j] = env.scenario.max_force
        pushed = _rollout(ForceEnv(name), [force] * 60, actions)
        assert not np.array_equal(calm, pushed), f"{name}: force {env.scenario.axes[j]} is dead"
    dead = ({"x", "y", "z"} - set(env.scenario.axes)).pop()
    ignored = _rollout(ForceEnv(name), [None] * 60, actions, raw_component="xyz".index(dead))
    np.testing.assert_array_equal(calm, ignored)  # why that component is not offered


def test_no_force_equals_stock_gymnasium_and_forces_are_cleared():
    ours, stock = gym.make("m2td3/HopperAdv-v0"), gym.make("Hopper-v5")
    np.testing.assert_array_equal(ours.reset(seed=2)[0], stock.reset(seed=2)[0])
    for action in np.random.default_rng(1).uniform(-1, 1, (30, 3)):
        np.testing.assert_array_equal(ours.step(action)[0], stock.step(action)[0])
    env = ours.unwrapped
    env.set_force([3.0, -2.0])
    _, _, _, _, info = ours.step(np.zeros(3))
    np.testing.assert_array_equal(info["force"], [3.0, -2.0])
    assert np.all(env.data.xfrc_applied == 0)  # one step only
    _, _, _, _, info = ours.step(np.zeros(3))
    np.testing.assert_array_equal(info["force"], [0.0, 0.0])
    env.set_force([1.0, 1.0])
    _, info = ours.reset(seed=0)
    np.testing.assert_array_equal(info["force"], [0.0, 0.0])
    np.testing.assert_array_equal(env.omega, [0.0, 0.0])


def test_a_force_given_on_reset_is_held_until_changed_and_reported_as_omega():
    """reset(options={"omega": f}) pushes with f at every step, as set_force(f) before each step
    would; it survives resets without options; set_force overrides it for one step only."""
    actions = np.random.default_rng(2).uniform(-1, 1, (40, 3))
    force = np.array([3.0, -2.0])
    held = ForceEnv("HopperAdv")
    _, info = held.reset(seed=4, options={"omega": force})
    np.testing.assert_array_equal(info["omega"], force)  # the force the first step gets
    pushed = ForceEnv("HopperAdv")
    pushed.reset(seed=4)
    calm = ForceEnv("HopperAdv")
    calm.reset(seed=4)
    for action in actions:
        pushed.set_force(force)
        expected = pushed.step(action)
        out = held.step(action)
        np.testing.assert_array_equal(out[0], expected[0])
        np.testing.assert_array_equal(out[4]["omega"], force)
        np.testing.assert_array_equal(out[4]["force"], force)  # the alias
        unpushed = calm.step(action)
    assert not np.array_equal(out[0], unpushed[0])
    _, info = held.reset(seed=4)
    np.testing.assert_array_equal(info["omega"], force)
    held.set_force([0.0, 5.0])
    np.testing.assert_array_equal(held.step(actions[0])[4]["omega"], [0.0, 5.0])
    np.testing.assert_array_equal(held.step(actions[1])[4]["omega"], force)
    _, info = held.reset(options={"omega": [0.0, 0.0]})
    np.testing.assert_array_equal(info["omega"], [0.0, 0.0])
    with pytest.raises(M2TD3Error, match=r"= 7 is outside \[-5, 5\]"):
        held.reset(options={"omega": [7.0, 0.0]})
    np.testing.assert_array_equal(held.omega, [0.0, 0.0])  # a refused force changes nothing


def test_bad_forces_are_one_line_errors():
    env = ForceEnv("Walker2dAdv", max_force=2.0)
    with pytest.raises(M2TD3Error, match=r"must be a vector of 2 number\(s\) \(force x, force z\)"):
        env.set_force([1.0])
    with pytest.raises(M2TD3Error, match=r"= 2.5 is outside \[-2, 2\]"):
        env.set_force([0.0, 2.5])
    with pytest.raises(M2TD3Error, match="max_force must be > 0"):
        ForceEnv("HopperAdv", max_force=0.0)
    with pytest.raises(M2TD3Error, match="unknown force scenario"):
        ForceEnv("AntAdv")


def test_adversary_action_box_maps_into_the_force_box():
    spec = EnvSpec(11, 3, 1.0, np.array([-5.0, -5.0]), np.array([5.0, 5.0]), np.zeros(2))
    algorithm = make_algorithm(
        "m2td3-adv", spec, Hyperparameters(hidden=(8, 8), start_steps=0, action_noise=100.0), 1000
    )
    state = algorithm.init(jax.random.PRNGKey(0))
    rng = np.random.default_rng(0)
    forces = np.array(
        [algorithm.step_omega(state, rng.normal(size=11), rng, 10) for _ in range(300)]
    )
    assert forces.min() >= -5.0 and forces.max() <= 5.0
    assert np.mean(np.abs(forces) == 5.0) > 0.5


def test_simultaneous_ascent_and_descent_on_a_fixed_critic():
    """Q(s, a_p, f) = a_p − f (f ≥ 0 here): the protagonist's step raises mean Q at the old
    adversary, the adversary's step lowers it at the old protagonist (eqs. 15-17)."""
    hp = Hyperparameters(hidden=(8, 8), lr_actor=1e-2)
    learner = make_learner(SPEC_1D, hp, 1000, critic_takes_omega=True)
    adversary = adversary_learner(SPEC_1D, hp, 1000)
    nets = init_networks(learner, jax.random.PRNGKey(0))
    nets = nets.replace(critic=linear_critic(learner, 2))
    start = init_adversary(adversary, jax.random.PRNGKey(1))
    batch = make_batch(64, SPEC_1D, 1.0)

    def objective(theta_p, theta_a):
        force = action_to_omega(learner, policy(adversary, theta_a, batch.obs))
        action = policy(learner, theta_p, batch.obs)
        return float(jnp.mean(q1(learner, nets.critic, batch.obs, action, force)))

    state = initial_state(nets, jax.random.PRNGKey(2), adversary=start)
    learned = delayed_update(learner, adversary, state, batch, jax.random.PRNGKey(3), 1000)
    actor, new_policy, loss = learned.nets.actor, learned.adversary, learned.actor_loss
    before = objective(nets.actor, start.actor)
    assert float(loss) == pytest.approx(-before, rel=1e-5)
    assert objective(actor, start.actor) > before
    assert objective(nets.actor, new_policy.actor) < before
    # the adversary's target follows by Polyak averaging
    np.testing.assert_allclose(
        np.asarray(new_policy.actor_target),
        np.asarray(0.995 * start.actor_target + 0.005 * new_policy.actor),
        rtol=1e-6,
    )


def test_worst_case_estimate_is_the_minimum_over_every_record():
    assert worst_of([[310.0, 120.5, 200.0], [90.25, 400.0], [150.0]]) == 90.25
    with pytest.raises(M2TD3Error, match="no recorded return"):
        worst_of([[], []])


@pytest.mark.long
def test_force_setting_cli_train_attack_and_table9(tmp_path):
    def cli(*args):
        quiet = ["--no-progress"] if args[0] in ("train", "evaluate") else []
        out = subprocess.run(
            [sys.executable, "-m", "m2td3.cli", *args, *quiet],
            capture_output=True,
            text=True,
            timeout=600,
        )
        assert out.returncode == 0, out.stderr
        return out.stdout

    for algorithm in ("m2td3-adv", "dr", "m3ddpg"):
        cli(
            "train",
            "--scenario",
            "InvertedPendulumAdv",
            "--algorithm",
            algorithm,
            "--steps",
            "300",
            "--set",
            "start_steps=100",
            "--set",
            "hidden=8,8",
            "--run-dir",
            str(tmp_path / algorithm),
        )
        printed = cli(
            "evaluate",
            str(tmp_path / algorithm),
            "--adversary",
            "--adversary-steps",
            "200",
            "--adversary-repeats",
            "2",
            "--record-every",
            "100",
            "--episodes",
            "2",
        )
        assert "worst case" in printed
        summary = read_json(RunFolder(tmp_path / algorithm).adversarial_summary)
        records = [r["return"] for a in summary["attacks"] for r in a["records"]]
        assert len(records) == 4  # 2 attacks × 2 records (min: tested by hand)
    config = read_json(RunFolder(tmp_path / "dr").config)
    assert config["hyperparameters"]["omega_per_step"] is True  # DR = random forces
    cli("report", str(tmp_path), "--out", str(tmp_path / "report"))
    table = ReportFolder(tmp_path / "report").table9_md.read_text()
    assert "**InvertedPendulumAdv**" in table and "| worst-case |" in table
    assert "m2td3-adv" in table and "dr" in table
