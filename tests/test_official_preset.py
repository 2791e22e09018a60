"""The `official-code` preset's D1, D2, D7, D8 and D9 (docs/algorithms.md), the off-by-one
details it reproduces (ties for the worst candidate, the odds floor) and ``omega_input``.

D1: nothing is learned while t <= T_rand (trainer.py 178-179 trains only when step >= start_steps;
its step counts from 0, ours from 1). D2: SoftM2TD3's Σ_ω decays from T_rand over max_steps/2.
D7: the buffer keeps μ(s) + noise unclipped, the env gets the clipped action. D8: one scalar
behaviour noise for every action dimension. D9: every episode reset with the run seed.
"""

from __future__ import annotations

import dataclasses
from types import SimpleNamespace

import gymnasium
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from m2td3.algorithms import EnvSpec, make_algorithm, preset_hyperparameters
from m2td3.algorithms.base import (
    ADDED_LATER,
    Hyperparameters,
    omega_std_fraction,
    transition_layout,
)
from m2td3.algorithms.m2td3 import fresh_candidates
from m2td3.algorithms.td3 import Learner, critic_inputs, init_networks, make_learner, q1
from m2td3.errors import M2TD3Error
from m2td3.scenarios import OmegaVectorEnv
from m2td3.training import loop as training_loop
from m2td3.training.buffer import ReplayBuffer
from m2td3.training.loop import SeedRun, TrainConfig, train

SCENARIO = "InvertedPendulum-1"  # Ω = pole mass in [1, 31], A = [-3, 3], 4 observations
WARMUP = 120


def _config(preset: str, **overrides) -> TrainConfig:
    small = {"start_steps": WARMUP, "batch_size": 16, "hidden": (16, 16), **overrides}
    return TrainConfig.create(
        SCENARIO, "m2td3", seed=3, preset=preset, steps=1000, log_interval=1000, overrides=small
    )


def _train(tmp_path, name: str, config: TrainConfig, stop_after: int):
    result = train(config, tmp_path / name, stop_after=stop_after)
    assert result.steps == stop_after
    initial = result.algorithm.init(jax.random.PRNGKey(config.seed))  # as the loop starts
    return initial, result.state


def _same(a, b) -> bool:
    return bool(np.array_equal(np.asarray(a), np.asarray(b)))


# -- D1 ------------------------------------------------------------------------------------------
def test_official_code_learns_nothing_until_t_rand(tmp_path):
    """p_thre = 0.3 > 1/N = 0.2 would re-draw every candidate at any refresh: so unchanged
    candidates also prove that the episode-start refresh never ran during the warm-up."""
    config = _config("official-code", probability_threshold=0.3)
    initial, state = _train(tmp_path, "warmup", config, stop_after=WARMUP)
    for name in ("critic", "critic_target", "actor", "actor_target"):
        assert _same(getattr(state.nets, name), getattr(initial.nets, name)), name
    assert _same(state.candidates.logits, initial.candidates.logits)
    np.testing.assert_array_equal(np.asarray(state.candidates.probs), np.full(5, 0.2, np.float32))


@pytest.mark.long
def test_official_code_starts_learning_right_after_t_rand(tmp_path):
    config = _config("official-code")
    # t = T_rand + 1 (their step T_rand): the first update, odd t, so the critic only.
    initial, state = _train(tmp_path, "one", config, stop_after=WARMUP + 1)
    assert not _same(state.nets.critic, initial.nets.critic)
    assert _same(state.nets.actor, initial.nets.actor)
    assert _same(state.nets.critic_target, initial.nets.critic_target)
    # t = T_rand + 2: the first actor, candidate, frequency and target update.
    initial, state = _train(tmp_path, "two", config, stop_after=WARMUP + 2)
    assert not _same(state.nets.actor, initial.nets.actor)
    assert not _same(state.nets.actor_target, initial.nets.actor_target)
    worst = int(state.candidates.worst)
    logits, start = np.asarray(state.candidates.logits), np.asarray(initial.candidates.logits)
    assert not np.array_equal(logits[worst], start[worst])  # only ω̂_k' descends
    np.testing.assert_array_equal(np.delete(logits, worst, 0), np.delete(start, worst, 0))
    # One frequency update from p = 1/5: p_k' - p_other = 1/T_last with T_last an episode length.
    probs = np.asarray(state.candidates.probs, np.float64)
    others = np.delete(probs, worst)
    np.testing.assert_allclose(others, others[0], rtol=1e-6)
    last_length = 1.0 / (probs[worst] - others[0])
    assert 1 <= round(last_length) <= 1000 and abs(last_length - round(last_length)) < 1e-2


@pytest.mark.long
def test_paper_preset_learns_during_the_warm_up(tmp_path):
    initial, state = _train(tmp_path, "paper", _config("paper"), stop_after=WARMUP)
    for name in ("critic", "critic_target", "actor", "actor_target"):
        assert not _same(getattr(state.nets, name), getattr(initial.nets, name)), name
    assert not _same(state.candidates.logits, initial.candidates.logits)
    assert not _same(state.candidates.probs, initial.candidates.probs)


# -- D2 ------------------------------------------------------------------------------------------
def test_soft_m2td3_official_omega_std_decays_from_t_rand_over_half_the_run():
    """Their SoftM2TD3: Σ_ω = 1·len/2, lowered by (0.5 - 0.05)·len / (max_steps/2) in each
    train() call, and the calls start at T_rand: 0.5 at T_rand, 0.5 - 0.45·(1/4)/(1/2) = 0.275
    a quarter run later, 0.05 from T_rand + max_steps/2 on."""
    max_steps, t_rand = 2_000_000, 100_000
    hp = preset_hyperparameters("official-code", "soft-m2td3").replace(start_steps=t_rand)
    steps = [0, t_rand, t_rand + max_steps // 4, t_rand + max_steps // 2, max_steps]
    got = [float(omega_std_fraction(hp, t, max_steps)) for t in steps]
    np.testing.assert_allclose(got, [0.5, 0.5, 0.275, 0.05, 0.05], rtol=1e-6)
    # M2TD3 in that code never calls the decay.
    m2td3 = preset_hyperparameters("official-code", "m2td3").replace(start_steps=t_rand)
    got = [float(omega_std_fraction(m2td3, t, max_steps)) for t in steps]
    np.testing.assert_allclose(got, [0.5] * len(steps), rtol=1e-6)


def test_paper_omega_std_decays_from_step_zero():
    max_steps = 2_000_000
    for algorithm in ("m2td3", "soft-m2td3"):
        hp = preset_hyperparameters("paper", algorithm).replace(start_steps=100_000)
        steps = [0, max_steps // 4, max_steps // 2, max_steps]
        got = [float(omega_std_fraction(hp, t, max_steps)) for t in steps]
        np.testing.assert_allclose(got, [0.5, 0.275, 0.05, 0.05], rtol=1e-6)


# -- D7 ------------------------------------------------------------------------------------------
def _record_stored_and_sent(monkeypatch, tmp_path, preset: str):
    """Train with a behaviour noise of 2·max_action (so most draws leave A) and record what the
    buffer stored and what the env received, step by step."""
    stored, sent = [], []
    add = ReplayBuffer.add

    def recording_add(self, obs, action, *rest):
        stored.append(np.array(action, np.float64))
        return add(self, obs, action, *rest)

    class Recorder(OmegaVectorEnv):  # the training loop's envs: one sub-env per seed
        def step(self, actions):
            sent.append(np.array(actions[0], np.float64))
            return super().step(actions)

    monkeypatch.setattr(ReplayBuffer, "add", recording_add)
    monkeypatch.setattr(training_loop, "OmegaVectorEnv", Recorder)
    steps = 3 * WARMUP
    train(_config(preset, action_noise=2.0), tmp_path / preset, stop_after=steps)
    assert len(stored) == len(sent) == steps
    return np.array(stored)[:, 0], np.array(sent)[:, 0]


@pytest.mark.long
def test_official_code_stores_the_unclipped_action_and_sends_the_clipped_one(monkeypatch, tmp_path):
    stored, sent = _record_stored_and_sent(monkeypatch, tmp_path, "official-code")
    warm, acting = slice(0, WARMUP), slice(WARMUP, None)
    np.testing.assert_allclose(stored[warm], sent[warm], atol=1e-6)  # uniform in A: no clip
    assert np.all(np.abs(sent) <= 3.0)
    np.testing.assert_allclose(sent[acting], np.clip(stored[acting], -3.0, 3.0), atol=1e-5)
    beyond = np.abs(stored[acting]) > 3.0
    assert beyond.mean() > 0.3  # N(μ, 6²) with |μ| <= 3 leaves [-3, 3] with p >= 0.38


@pytest.mark.long
def test_paper_stores_the_clipped_action(monkeypatch, tmp_path):
    stored, sent = _record_stored_and_sent(monkeypatch, tmp_path, "paper")
    np.testing.assert_allclose(stored, sent, atol=1e-6)
    assert np.all(np.abs(stored) <= 3.0)
    assert np.mean(np.abs(stored[WARMUP:]) == 3.0) > 0.3  # the clip was active


# -- omega_input ---------------------------------------------------------------------------------
SPEC_2D = EnvSpec(4, 1, 3.0, np.array([1.0, 1.0]), np.array([31.0, 11.0]), np.array([5.0, 10.0]))


def _learner(omega_input: str, spec: EnvSpec = SPEC_2D) -> Learner:
    hp = preset_hyperparameters("paper", "m2td3").replace(hidden=(8, 8), omega_input=omega_input)
    return make_learner(spec, hp, 1000, critic_takes_omega=True)


def test_normalized_omega_input_maps_the_bounds_to_minus_one_and_one():
    obs, action = jnp.ones((3, 4)) * 0.25, jnp.ones((3, 1)) * -0.5
    omega = jnp.array([[1.0, 1.0], [31.0, 11.0], [16.0, 6.0]])  # l, u, the midpoint
    normalized = np.asarray(critic_inputs(_learner("normalized"), obs, action, omega))
    np.testing.assert_array_equal(normalized[:, 5:], [[-1.0, -1.0], [1.0, 1.0], [0.0, 0.0]])
    np.testing.assert_array_equal(normalized[:, :5], np.asarray(jnp.concatenate([obs, action], 1)))
    raw = np.asarray(critic_inputs(_learner("raw"), obs, action, omega))
    np.testing.assert_array_equal(raw[:, 5:], np.asarray(omega))


def test_normalized_critic_sees_the_affine_image_of_omega():
    """Q with ``normalized`` on ω equals Q with ``raw`` on 2(ω - l)/len - 1, same weights."""
    normalized, raw = _learner("normalized"), _learner("raw")
    nets = init_networks(normalized, jax.random.PRNGKey(0))
    obs = jax.random.normal(jax.random.PRNGKey(1), (6, 4))
    action = jnp.zeros((6, 1))
    omega = jnp.array([[1.0, 1.0], [31.0, 11.0], [7.0, 3.0], [20.0, 9.5], [1.5, 10.0], [30, 2]])
    by_hand = 2.0 * (omega - SPEC_2D.omega_low) / (SPEC_2D.omega_high - SPEC_2D.omega_low) - 1.0
    np.testing.assert_allclose(
        np.asarray(q1(normalized, nets.critic, obs, action, omega)),
        np.asarray(q1(raw, nets.critic, obs, action, jnp.asarray(by_hand, jnp.float32))),
        rtol=1e-6,
    )


@pytest.mark.long
@pytest.mark.parametrize("omega_input", ["raw", "normalized"])
def test_candidates_and_episode_omega_stay_in_omega_units(omega_input):
    """InvertedPendulum-1's Ω = [1, 31]: the logged candidates and the episode's ω lie in it,
    and (five of them) not all in [-1, 1]."""
    spec = EnvSpec(4, 1, 3.0, np.array([1.0]), np.array([31.0]), np.array([5.0]))
    hp = preset_hyperparameters("paper", "m2td3").replace(
        hidden=(8, 8), start_steps=10, batch_size=8, omega_input=omega_input
    )
    algorithm = make_algorithm("m2td3", spec, hp, 1000)
    state = algorithm.init(jax.random.PRNGKey(0))
    rng = np.random.default_rng(0)
    layout = transition_layout(spec)
    rows = np.zeros((8, max(cut.stop for cut in layout.values())), np.float32)
    rows[:, layout["obs"]] = rng.normal(size=(8, 4))
    rows[:, layout["next_obs"]] = rng.normal(size=(8, 4))
    rows[:, layout["reward"]] = 1.0
    rows[:, layout["omega"]] = rng.uniform(1.0, 31.0, size=(8, 1))
    for step in range(11, 21):
        state, metrics = algorithm.update(state, rows, np.int32(step), np.int32(50))
    candidates = np.asarray(metrics["candidate_omega"])
    assert candidates.shape == (5, 1)
    assert np.all((candidates >= 1.0) & (candidates <= 31.0))
    assert np.any(np.abs(candidates) > 1.0)
    draws = np.array([algorithm.episode_omega(state, rng, 500)[0] for _ in range(200)])
    assert np.all((draws >= 1.0) & (draws <= 31.0)) and np.any(draws > 1.0)


# -- D8: one behaviour-noise draw shared by every action dimension ------------------------------
def _behaviour_noise(preset: str) -> np.ndarray:
    """What behaviour_action adds to a zero mean on a 6-dimensional A = [-1, 1]^6, after T_rand."""
    hp = preset_hyperparameters(preset, "m2td3").replace(start_steps=0, action_noise=0.3)
    run = SimpleNamespace(
        hp=hp,
        rng=np.random.default_rng(0),
        low=-np.ones(6),
        high=np.ones(6),
        algorithm=SimpleNamespace(spec=SimpleNamespace(max_action=1.0)),
    )
    draws = [SeedRun.behaviour_action(run, 1, np.zeros(6)) for _ in range(200)]
    sent = np.array([s for s, _ in draws])
    stored = np.array([s for _, s in draws])
    assert np.all(np.abs(sent) <= 1.0)
    return stored


def test_official_code_adds_one_scalar_noise_to_every_action_dimension():
    noise = _behaviour_noise("official-code")  # unclipped (D7), so the draw itself
    np.testing.assert_array_equal(noise, np.repeat(noise[:, :1], 6, axis=1))
    assert abs(noise[:, 0].std() - 0.3) < 0.05


def test_paper_draws_the_behaviour_noise_per_dimension():
    noise = _behaviour_noise("paper").clip(-0.999, 0.999)  # clipped to A: compare the inside
    correlation = np.corrcoef(noise.T)[np.triu_indices(6, 1)]
    assert np.all(np.abs(correlation) < 0.3)  # independent draws (200 samples)


# -- D9: every episode reset with the run seed ---------------------------------------------------
def _episode_starts(monkeypatch, tmp_path, preset: str) -> np.ndarray:
    starts = []

    class Recorder(OmegaVectorEnv):  # the training loop's envs: one sub-env per seed
        def reset(self, **kwargs):
            obs, info = super().reset(**kwargs)
            starts.append(np.array(obs[0], np.float64))
            return obs, info

    monkeypatch.setattr(training_loop, "OmegaVectorEnv", Recorder)
    train(_config(preset), tmp_path / preset, stop_after=WARMUP)  # uniform actions: short episodes
    assert len(starts) > 3
    return np.array(starts)


def test_official_code_starts_every_episode_from_the_run_seeds_state(monkeypatch, tmp_path):
    starts = _episode_starts(monkeypatch, tmp_path, "official-code")
    np.testing.assert_array_equal(starts, np.repeat(starts[:1], len(starts), axis=0))
    expected, _ = gymnasium.make(f"m2td3/{SCENARIO}-v0").reset(seed=3)  # env.seed(seed); reset()
    np.testing.assert_allclose(starts[0], expected)


def test_paper_seeds_each_episode_differently(monkeypatch, tmp_path):
    starts = _episode_starts(monkeypatch, tmp_path, "paper")
    assert len({tuple(s) for s in starts}) == len(starts)


def test_a_config_written_before_d8_and_d9_existed_still_loads_with_the_old_behaviour():
    saved = dataclasses.asdict(preset_hyperparameters("paper", "m2td3"))
    older = {k: v for k, v in saved.items() if k not in ADDED_LATER}
    loaded = Hyperparameters.from_json(older)
    assert (loaded.action_noise_shared, loaded.reset_seed) == (False, "per_episode")
    with pytest.raises(M2TD3Error, match="missing gamma"):
        Hyperparameters.from_json({k: v for k, v in older.items() if k != "gamma"})


# -- off-by-one details reproduced in the learner (docs/algorithms.md) --------------------------
SPEC_1D = EnvSpec(4, 1, 3.0, np.array([1.0]), np.array([31.0]), np.array([5.0]))


def _worst_of_equal_candidates(preset: str) -> int:
    """k' of an actor update where all five candidates are the same ω̂ (equal means)."""
    hp = preset_hyperparameters(preset, "m2td3").replace(hidden=(8, 8), start_steps=0, batch_size=8)
    algorithm = make_algorithm("m2td3", SPEC_1D, hp, 1000)
    state = algorithm.init(jax.random.PRNGKey(0))
    state = state.replace(candidates=state.candidates.replace(logits=jnp.zeros((5, 1))))
    layout = transition_layout(SPEC_1D)
    rows = np.zeros((8, max(cut.stop for cut in layout.values())), np.float32)
    rows[:, layout["obs"]] = np.random.default_rng(0).normal(size=(8, 4))
    rows[:, layout["omega"]] = 16.0
    state, _ = algorithm.update(state, rows, np.int32(2), np.int32(50))  # even t: actor update
    means = np.asarray(state.candidates.objective)
    assert np.all(means == means[0])  # a genuine tie
    return int(state.candidates.worst)


@pytest.mark.long
def test_official_code_gives_a_tie_for_the_worst_candidate_to_the_last_index():
    """Their _update_actor keeps k' on `policy_loss >= worst` over k in order (m2td3.py 403)."""
    assert _worst_of_equal_candidates("official-code") == 4
    assert _worst_of_equal_candidates("paper") == 0  # argmin


def _fresh_logits(monkeypatch, preset: str, fraction: float) -> np.ndarray:
    """The initial logits of candidates whose U(Ω) draw lands at ``fraction`` of Ω."""
    hp = preset_hyperparameters(preset, "m2td3").replace(hidden=(8, 8))
    learner = make_learner(SPEC_1D, hp, 1000, critic_takes_omega=True)

    def draw(key, shape, dtype=jnp.float32, minval=0.0, maxval=1.0):
        return jnp.broadcast_to(minval + fraction * (maxval - minval), shape).astype(dtype)

    with monkeypatch.context() as patch:
        patch.setattr(jax.random, "uniform", draw)
        logits, _ = fresh_candidates(learner, jax.random.PRNGKey(0))
    return np.asarray(logits)


def test_official_code_floors_a_candidates_initial_odds_at_1e_5(monkeypatch):
    """HatOmegaNetwork: log(max(odds, 1e-5)) (utils/network.py 182-187)."""
    official = _fresh_logits(monkeypatch, "official-code", 0.0)
    np.testing.assert_allclose(official, np.log(1e-5), rtol=1e-6)
    paper = _fresh_logits(monkeypatch, "paper", 0.0)
    np.testing.assert_allclose(paper, np.log(1e-6 / (1 - 1e-6)), rtol=1e-5)
    # Anywhere else the two are the same bits.
    for fraction in (0.001, 0.3, 0.999):
        np.testing.assert_array_equal(
            _fresh_logits(monkeypatch, "official-code", fraction),
            _fresh_logits(monkeypatch, "paper", fraction),
        )
