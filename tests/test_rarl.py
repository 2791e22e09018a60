"""RARL: ω chosen per step by the adversary inside Ω, alternating phases, zero-sum rewards."""

from __future__ import annotations

import jax
import numpy as np
import pytest
from helpers import transition_rows

from m2td3.algorithms import EnvSpec, Hyperparameters, make_algorithm
from m2td3.algorithms.base import transition_layout
from m2td3.algorithms.rarl import action_to_omega, omega_to_action
from m2td3.run_folder import RunFolder, TrainConfig, load_npz, read_metrics, scenario_spec
from m2td3.run_folder.state import BUFFER
from m2td3.training.loop import train

SPEC = EnvSpec(2, 1, 1.0, np.array([1.0]), np.array([3.0]), np.array([2.0]))
HP = Hyperparameters(
    hidden=(32, 32), lr_actor=1e-3, lr_critic=1e-3, start_steps=0, rarl_phase_steps=10
)


def test_adversary_action_maps_onto_omega_and_stays_inside():
    np.testing.assert_allclose(
        action_to_omega(SPEC, np.array([-1.0, 0.0, 1.0, 7.0])), [1.0, 2.0, 3.0, 3.0]
    )
    np.testing.assert_allclose(omega_to_action(SPEC, np.array([1.0, 2.5])), [-1.0, 0.5])
    algorithm = make_algorithm("rarl-td3", SPEC, HP.replace(action_noise=50.0), 1000)
    state = algorithm.init(jax.random.PRNGKey(0))
    rng = np.random.default_rng(0)
    draws = np.array([algorithm.step_omega(state, rng.normal(size=2), rng, 5) for _ in range(500)])
    assert draws.min() >= 1.0 and draws.max() <= 3.0
    assert np.mean(draws == 3.0) > 0.3 and np.mean(draws == 1.0) > 0.3  # the noise saturates


def test_phases_alternate_and_the_adversary_learns_to_minimise_the_reward():
    """r = -ω: whatever the protagonist does, the adversary's best response is ω = u (a_ν = 1)."""
    n = 4000
    rng = np.random.default_rng(0)
    obs = np.ones((n, 2))
    omega = rng.uniform(1.0, 3.0, size=(n, 1))
    rows = transition_rows(
        SPEC, obs, rng.uniform(-1, 1, (n, 1)), -omega[:, 0], obs, np.ones(n), omega
    )
    algorithm = make_algorithm("rarl-td3", SPEC, HP, 10_000)
    state = algorithm.init(jax.random.PRNGKey(1))
    for t in range(1, 1201):
        before_p = np.asarray(state.nets.critic).copy()
        before_a = np.asarray(state.adversary.nets.critic).copy()
        state, metrics = algorithm.update(
            state, rows[rng.integers(0, n, 100)], np.int32(t), np.int32(1)
        )
        adversary_phase = ((t - 1) // 10) % 2 == 1
        assert int(metrics["adversary_phase"]) == adversary_phase
        changed_p = not np.array_equal(before_p, np.asarray(state.nets.critic))
        changed_a = not np.array_equal(before_a, np.asarray(state.adversary.nets.critic))
        assert (changed_p, changed_a) == (not adversary_phase, adversary_phase)
    a_nu = np.asarray(algorithm.act(state.adversary.nets.actor, np.ones((1, 2), np.float32)))
    assert a_nu[0, 0] > 0.9


@pytest.mark.long
def test_rarl_run_saves_the_adversary_and_sets_omega_every_step(tmp_path):
    config = TrainConfig.create(
        "Hopper-2",
        "rarl-ddpg",
        steps=400,
        checkpoint_interval=200,
        log_interval=100,
        overrides={"start_steps": 100, "hidden": (16, 16), "rarl_phase_steps": 150},
    )
    train(config, tmp_path / "run")
    files = RunFolder(tmp_path / "run")
    assert files.adversary_steps() == files.policy_steps() == [200, 400]
    phases = [r["adversary_phase"] for r in read_metrics(tmp_path / "run", "train")]
    assert phases == [0, 1, 1, 0]  # steps 100..400 with phases of 150 steps
    assert config.hyperparameters.n_critics == 1  # DDPG learners
    # The ω stored with every transition (the final state's replay buffer), step by step.
    stored = load_npz(files.latest_state_dir() / BUFFER, "replay buffer", ("rows",))["rows"]
    omegas = stored[:, transition_layout(scenario_spec("Hopper-2"))["omega"]]
    assert len(omegas) == 400 and np.all((omegas >= 0.1) & (omegas <= 3.0))
    changed = np.any(omegas[1:] != omegas[:-1], axis=1)
    assert changed.all()  # a fresh ω at every step, within episodes too (not per episode)
