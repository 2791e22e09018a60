"""TRPO maths (GAE, KL bound, line search, a bandit probe) and the RARL (TRPO) loop."""

from __future__ import annotations

import itertools
import json
from dataclasses import replace

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from m2td3.algorithms.trpo import TRPO, Rollout, TRPOConfig, conjugate_gradient
from m2td3.run_folder import RunFolder, TrainConfig, load_policy, read_metrics
from m2td3.run_folder.state import LEARNER
from m2td3.training.loop import train


def _learner(**config):
    return TRPO(2, 1, 1.0, (16, 16), gamma=0.5, config=TRPOConfig(**config))


def _rollout(obs, action, reward, done, terminated=None):
    n = len(reward)
    f = lambda x: jnp.asarray(np.asarray(x, np.float32))  # noqa: E731
    return Rollout(
        obs=f(obs),
        action=f(action),
        reward=f(reward),
        next_obs=f(obs),
        terminated=f(done if terminated is None else terminated),
        done=f(done),
        mask=jnp.ones(n),
    )


def test_conjugate_gradient_solves_a_small_system():
    a = jnp.array([[4.0, 1.0], [1.0, 3.0]])
    x = conjugate_gradient(lambda v: a @ v, jnp.array([1.0, 2.0]), 10)
    np.testing.assert_allclose(np.asarray(a @ x), [1.0, 2.0], atol=1e-5)


def test_gae_by_hand_with_a_zero_value_function():
    """V ≡ 0, γ = λ = 0.5: A_t = r_t + 0.25·A_{t+1}, cut where an episode ends."""
    learner = _learner(gae_lambda=0.5)
    state = learner.init(jax.random.PRNGKey(0))
    state = state.replace(value=jnp.zeros_like(state.value))
    rollout = _rollout(np.ones((5, 2)), np.zeros((5, 1)), [1, 2, 3, 4, 5], [0, 0, 1, 0, 1])
    advantages, returns = learner.advantages(state.value, rollout)
    np.testing.assert_allclose(
        np.asarray(advantages),
        [1 + 0.25 * (2 + 0.25 * 3), 2 + 0.25 * 3, 3, 4 + 0.25 * 5, 5],
        rtol=1e-6,
    )
    np.testing.assert_allclose(np.asarray(returns), np.asarray(advantages))


def _bandit_batch(learner, policy, key, n=512):
    obs = jnp.ones((n, 2))
    action = learner.sample(policy, obs, key)
    reward = -((action[:, 0] - 0.3) ** 2)
    return obs, action, reward


def test_policy_step_respects_the_kl_bound_and_improves_the_surrogate():
    learner = _learner(max_kl=0.01)
    state = learner.init(jax.random.PRNGKey(0))
    obs, action, reward = _bandit_batch(learner, state.policy, jax.random.PRNGKey(1))
    new, info = learner.policy_step(state.policy, obs, action, reward, jnp.ones(len(reward)))
    assert bool(info["accepted"]) and float(info["surrogate_gain"]) > 0
    kl = float(learner.kl(state.policy, new, obs, jnp.ones(len(reward))))
    assert 0 < kl <= 0.01 + 1e-7
    assert kl == pytest.approx(float(info["kl"]), rel=1e-5)


def test_line_search_rejects_worsening_steps_and_backtracks_into_the_kl_radius():
    learner = _learner(max_kl=0.01, backtrack_steps=20, backtrack_ratio=0.5)
    state = learner.init(jax.random.PRNGKey(0))
    obs, action, reward = _bandit_batch(learner, state.policy, jax.random.PRNGKey(1))
    mask = jnp.ones(len(obs))
    adv = (reward - reward.mean()) / reward.std()
    old_lp = learner.log_prob(state.policy, obs, action)
    objective = lambda p: learner.surrogate(p, obs, action, adv, old_lp, mask)  # noqa: E731
    kl = lambda p: learner.kl(state.policy, p, obs, mask)  # noqa: E731
    ascent = jax.grad(objective)(state.policy)
    # A step against the gradient worsens the surrogate at every scale: rejected.
    new, info = learner.line_search(state.policy, -1e-3 * ascent, objective, kl)
    assert not bool(info["accepted"])
    np.testing.assert_array_equal(np.asarray(new), np.asarray(state.policy))
    # A far too long ascent step breaks the KL bound at first: the search halves it until
    # it fits, and the accepted step satisfies the bound.
    huge = 5.0 * ascent / jnp.linalg.norm(ascent)
    assert float(kl(state.policy + huge)) > 0.01
    new, info = learner.line_search(state.policy, huge, objective, kl)
    assert bool(info["accepted"]) and float(kl(new)) <= 0.01
    assert float(objective(new)) > float(objective(state.policy))
    # Zero advantages: no step can improve, the policy stays.
    new, info = learner.policy_step(state.policy, obs, action, jnp.zeros(len(obs)), mask)
    assert not bool(info["accepted"])
    np.testing.assert_array_equal(np.asarray(new), np.asarray(state.policy))


def test_trpo_learns_the_bandit_optimum():
    learner = _learner(max_kl=0.05)
    state = learner.init(jax.random.PRNGKey(0))
    update = jax.jit(learner.update)
    key = jax.random.PRNGKey(3)
    for _ in range(60):
        key, sub = jax.random.split(key)
        obs, action, reward = _bandit_batch(learner, state.policy, sub)
        state, _ = update(state, _rollout(obs, action, reward, np.ones(len(reward))))
    mean = float(learner.mean(state.policy, jnp.ones((1, 2)))[0, 0])
    assert abs(mean - 0.3) < 0.1


def _config(steps=2400, **extra):
    return TrainConfig.create(
        "InvertedPendulum-1",
        "rarl-trpo",
        seed=2,
        steps=steps,
        checkpoint_interval=1200,
        state_interval=500,
        overrides={"hidden": (16, 16), "trpo_batch_steps": 400, **extra},
    )


def _state_bytes(run):
    return (RunFolder(run).latest_state_dir() / LEARNER).read_bytes()


@pytest.mark.long
def test_rarl_trpo_run_is_deterministic_resumable_and_loadable(tmp_path):
    full = train(_config(), tmp_path / "full")
    again = train(_config(), tmp_path / "again")
    assert _state_bytes(full.run_dir) == _state_bytes(again.run_dir)
    cut = tmp_path / "cut"
    train(_config(), cut, stop_after=1500)
    assert json.loads(RunFolder(cut).state_pointer.read_text())["step"] < 1500
    train(_config(), cut, resume=True)
    assert _state_bytes(cut) == _state_bytes(full.run_dir)
    files = RunFolder(full.run_dir)
    assert files.summary.exists()
    # Saved at the end of the first TRPO iteration past each 1200-step interval (a batch of
    # 400 steps overruns by up to one episode), and at the end of the run.
    steps = files.policy_steps()
    assert files.adversary_steps() == steps and len(steps) == 2
    assert 1200 <= steps[0] < 1200 + 400 + 1000 and steps[1] == 2400
    act = load_policy(full.run_dir)
    assert act(np.zeros(4)).shape == (1,)
    phases = [record["adversary_phase"] for record in read_metrics(full.run_dir, "train")]
    assert phases[:4] == [0, 1, 0, 1]


def test_trpo_hyperparameters_validate():
    with pytest.raises(Exception, match="trpo_batch_steps"):
        replace(_config().hyperparameters, trpo_batch_steps=0)


def test_trpo_step_settings_are_hyperparameters_recorded_and_used(tmp_path, monkeypatch):
    """``--set trpo_max_kl=…`` (and the other TRPO settings) reach both players' TRPO and
    config.json; an older config without them loads with the values the code had."""
    from m2td3.training import onpolicy

    seen: list[TRPOConfig] = []
    original = onpolicy.TRPO

    def recording(*args):
        seen.append(args[-1])
        return original(*args)

    monkeypatch.setattr(onpolicy, "TRPO", recording)
    config = TrainConfig.create(
        "InvertedPendulum-1",
        "rarl-trpo",
        seed=0,
        steps=400,
        overrides={
            "hidden": (8, 8),
            "trpo_batch_steps": 200,
            "trpo_max_kl": 0.02,
            "trpo_gae_lambda": 0.9,
            "trpo_value_epochs": 2,
        },
    )
    train(config, tmp_path / "run")
    assert len(seen) == 2  # protagonist and adversary
    assert all(c.max_kl == 0.02 and c.gae_lambda == 0.9 and c.value_epochs == 2 for c in seen)
    assert all(c.cg_iterations == TRPOConfig().cg_iterations for c in seen)
    recorded = json.loads(RunFolder(tmp_path / "run").config.read_text())["hyperparameters"]
    assert recorded["trpo_max_kl"] == 0.02 and recorded["trpo_value_lr"] == 1e-3
    old = {
        k: v for k, v in recorded.items() if not k.startswith("trpo_") or k == "trpo_batch_steps"
    }
    from m2td3.algorithms.base import Hyperparameters

    loaded = Hyperparameters.from_json(old)
    assert loaded.trpo_max_kl == TRPOConfig().max_kl and loaded.trpo_init_log_std == -0.5
    with pytest.raises(Exception, match="trpo_gae_lambda must lie in"):
        replace(loaded, trpo_gae_lambda=1.5)


def test_rarl_trpo_logs_each_episodes_own_length(tmp_path):
    """An episode record's length is that episode's steps, not the iteration's running count
    (the columns are reset per iteration, not per episode)."""
    train(_config(steps=1200), tmp_path / "run")
    records = read_metrics(tmp_path / "run", "episode")
    assert len(records) >= 2 and all(1 <= r["length"] <= 1000 for r in records)
    ends = [0] + [r["step"] for r in records]
    assert [r["length"] for r in records] == [b - a for a, b in itertools.pairwise(ends)]


@pytest.mark.long
def test_rarl_trpo_takes_callbacks_and_evaluates_in_the_background(tmp_path):
    seen: list[tuple[str, int]] = []

    def stop_after_first_checkpoint(info):
        seen.append((info["event"], info["step"]))
        return "stop" if info["event"] == "checkpoint" else None

    cut = tmp_path / "cut"
    train(_config(), cut, callbacks=[stop_after_first_checkpoint])
    first = RunFolder(cut).policy_steps()
    assert len(first) == 1 and not RunFolder(cut).finished()
    assert ("checkpoint", first[0]) in seen and all(step <= first[0] for _, step in seen)
    assert {event for event, _ in seen} == {"checkpoint", "log"}
    train(_config(), cut, resume=True)  # the stop left a resumable state at the iteration end
    full = train(_config(), tmp_path / "full")
    assert _state_bytes(cut) == _state_bytes(full.run_dir)

    from m2td3.training.background import EvaluateEvery
    from m2td3.workflows import JOB_MODULE

    every = EvaluateEvery(1200, 2, 1, job=JOB_MODULE)
    evaluated = train(_config(), tmp_path / "eval", evaluate_every=every)
    steps = RunFolder(evaluated.run_dir).policy_steps()
    assert [r["step"] for r in read_metrics(evaluated.run_dir, "eval")] == steps
