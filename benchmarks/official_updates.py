"""Update-level equivalence of our ``official-code`` learner and the authors' agent (issue 21).

Run through ``benchmarks/compare_official.py --updates N`` (see its docstring and
docs/algorithms.md); the functions here are that mode.

Both agents are built on the same scenario spec: theirs (``M2TD3`` or ``SoftM2TD3``, imported from
the checkout at run time, never copied) from their config files, ours with
``make_algorithm(name, spec, preset_hyperparameters("official-code", name))``. Their initial
policy, twin critics, targets and candidate weights (the logits of ω̂_k) are copied into ours;
both start with fresh Adam states and p_k = 1/N. Then both get the same N mini-batches, drawn once
(``make_batches``: 100 rows each, actions drawn in ±1.5·max_action so about a third of them lie
outside A as the unclipped actions of their buffer do, about 10 % terminal rows, ω ~ U(Ω)):

- theirs through ``agent.train(step)`` itself, with ``_buffer2batch`` replaced by the batch;
- ours through ``algorithm.update(state, rows, step, last_episode_length)``, the compiled update
  the training loop calls.

Both get the same step number (their 0-based count, from T_rand on) so that the actor, candidate,
frequency and target updates run on the same calls; the parity of the training loops differs by
one (docs/algorithms.md, "Off-by-one differences"), which this check leaves out on purpose. The
episode length the frequency update divides by changes along a schedule, the same for both:
per episode (``EPISODE_LENGTHS``, the default: 1000, 3, 1000, 1, 40, 2, 1000, 5, so that short
and long T_last reach actor updates and p_k crosses p_thre) or issue 21's per-update cycle
(``LENGTHS``, ``lengths="cycle"``). Every ``episode_every`` updates an episode starts: their
``get_omega()`` and our ``on_episode_start`` refresh the candidates; the refreshed indices and
the p_k must agree, and their freshly drawn candidates are then copied into ours (the two draw
from different random streams). Before the updates in ``ties`` two candidates are made
bit-identical in both (``make_tie``): the next actor update sees an exact tie for the worst
mean (the official `>=` gives it to the last index), the next episode start a pair at distance 0.

Also compared per update: the critic loss (their two ``F.mse_loss`` values, recorded, against
our ``critic_loss``; relative, ``LOSS_REL`` = 1e-5), which reads the TD target directly (γ, the
target noises and clips, the target networks): 1e-7 to 7e-7 without a perturbation over 40
updates, 1e-5 to 2e-4 at the first update with one of them 10 % off; and Σ_ω, the behaviour
std of the episode ω draw (D2): their ``omega_std`` after ``train(step)`` against our
``omega_std_fraction`` for an episode starting at ``step + 1``, |Δ| ≤ ``SIGMA_ABS`` = 1e-6·len
(one step of SoftM2TD3's decay is 0.45·len / (max_steps / 2) = 9e-6·len at 100k steps). The
actor objective (their worst mean, or Σ p_k J_k, against our ``actor_loss``) is reported,
relative to mean |Q|, not judged: it is ~1e-5 of mean |Q| at update 0 already, without any
perturbation.

Target-policy smoothing noise is fed identically (``noise="fed"``): our update derives its normal
draws from ``state.key`` (``algorithms/m2td3.py``, ``update``: ``key, k_critic, k_refresh =
split(key, 3)``, then ``k_action, k_omega = split(k_critic)``); the same draws are computed
on the host and handed to their ``torch.randn_like`` calls (action first, then ω), so both scale
and clip the same standard normals. ``noise="zero"`` turns both noises off instead (their
``policy_noise`` and ``omega_noise``, our ``target_action_noise`` and ``target_omega_std``).

Reported per update: max |Δ| of the actor, the two critics, the target actor, the target
critics, ω̂_k and p_k, and whether the worst candidate k' agrees (with the gap between their two
lowest candidate means, to tell a near-tie from a disagreement).

Tolerance ("float32 drift"). Both agents compute in float32 with different kernels (PyTorch's
and XLA's summation orders; PyTorch's CPU matrix products are not even bit-reproducible from one
run to the next), so after the first update every parameter differs by a few ulps (~1e-8 for
weights of ~0.1). Two mechanisms then amplify such differences, and only these:

- Adam divides each step by √v̂: a parameter whose gradient is small or near-cancelling gets a
  step of about ``lr`` in both, but of a direction set by rounding; two such steps differ by at
  most ``2·lr`` per update (``ADAM_STEP``), so max |Δ| ≤ 2·lr·n after n updates, for any one
  parameter.
- A ReLU whose pre-activation lies within the two runs' difference of zero (for one sample of one
  batch) is on in one run and off in the other; the gradients of that unit's weights then differ
  by O(1/batch) of their size, Adam turns that into steps differing by a few % of ``lr``, and
  the next batches carry it on. Measured: the first such event after 20-45 updates, after which
  the bulk grows by about a factor 10 every 20-30 updates (median |Δ| of the actor 1e-8 at 10
  updates, 4e-8 at 40, 7e-7 at 70, 4e-6 at 100 in M2TD3 on HalfCheetah-1).

A difference in an update rule (a learning rate or τ off by 10 %, γ, the refreshed p, a clip)
moves most parameters, not a few: so besides max |Δ| ≤ 2·lr·n, the bulk is judged, per network:
the median of |Δ| over its parameters ≤ 1e-6 and the 90th percentile ≤ 1e-5 (``BULK``). That
holds with a margin of 5-100 over the first 40 updates (the test runs fewer), and fails within 40
updates for lr_actor or lr_critic 3.3e-4 instead of 3e-4 (first update), τ 0.0055 (update 6), the
target-action clip 0.45 (update 26) and γ 0.991 (update 32) (``--ours-set``; issue 21's
schedule, judged on the parameters alone: with the critic loss and the schedule of today, every
such perturbation fails within 0-8 updates, benchmarks/agreement_sensitivity.py); beyond ~70
updates float32 drift itself reaches it, so use N ≤ 50. ω̂_k and p_k get no Adam amplification
of their own: |Δω̂_k| ≤ ``OMEGA_ABS`` = 1e-5·len(Ω) and |Δp_k| ≤ ``PROB_ABS`` = 1e-5 (p is float32
in ours, float64 in theirs; lr_omega off by 10 % fails it within 3 updates). The worst candidate
must agree at every actor update unless their two lowest candidate means are within ``TIE_REL`` =
1e-5 (relative), a float32 near-tie; either way the check stops there (the runs would follow
different candidates) and says which. The refresh must pick the same candidates, with the same p
within ``PROB_ABS``, and (constructed cases) the ones the official rule picks by hand.
"""

from __future__ import annotations

import contextlib
import io
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

if __package__:  # imported as benchmarks.<name> (the tests)
    from benchmarks import official_agent
else:  # run as a script: its folder is first on sys.path
    import official_agent

ADAM_STEP = 2.0  # × lr: the most two Adam steps of one parameter can differ by, per update
BULK = {50: 1e-6, 90: 1e-5}  # percentile of |Δ| over a network's parameters -> its limit
OMEGA_ABS = 1e-5
PROB_ABS = 1e-5
TIE_REL = 1e-5

LOSS_REL = 1e-5  # |Δ| / |theirs| of the critic loss and the actor objective, per update
SIGMA_ABS = 1e-6  # |ΔΣ_ω| / len(Ω): float32 rounding is 3e-8; one step of D2's decay is 9e-6

#: ``lengths="cycle"`` (the schedule of issue 21): the episode length (the frequency update's
#: 1/T) used for update i, cycling. With T_rand even and policy_delay 2 the actor updates (even
#: i) only ever see 1000 and 40: the short lengths fall on critic-only updates.
LENGTHS = (1000, 5, 40, 3, 1000, 8)
#: ``lengths="episodes"`` (issue 32, the default): T_last of episode e (the updates between two
#: episode starts; episode 0 is the one before the first start), cycling. It changes only at an
#: episode start, as in the training loop, and every episode holds actor updates, so each length
#: reaches the frequency update: T = 1 sets p to the one-hot of k' (the next start refreshes the
#: other four, a cascade of the mean-of-others p), T = 2 and 3 move p by 1/2 and 1/3 (p_thre is
#: crossed), 1000 and 40 by little.
EPISODE_LENGTHS = (1000, 3, 1000, 1, 40, 2, 1000, 5)
#: Updates before which two candidates are made bit-identical (``make_tie``): a worst-case tie
#: that the official `>=` gives to the last index, and a pair at distance 0 that the next
#: episode start must refresh (its first member).
TIES = (8, 20)

NETWORKS = ("actor", "critic", "actor_target", "critic_target")


# -- building the pair ---------------------------------------------------------------------------
@dataclass
class Pair:
    """Their agent and ours, in step."""

    algorithm_name: str
    theirs: Any  # their M2TD3 / SoftM2TD3 instance
    algorithm: Any  # our Algorithm record
    learner: Any  # our td3.Learner (same structure as the algorithm's), for (un)flattening
    state: Any  # our LearnerState
    spec: Any
    noise: str
    algorithm_steps: int = 100_000  # the run length our Σ_ω schedule is relative to
    log: list[dict[str, Any]] = field(default_factory=list)


def _linear_layers(module: Any, suffix: str = "") -> list[Any]:
    """Their MLP's nn.Linear layers in order (input, hidden..., output)."""
    hidden = getattr(module, f"hidden_layers{suffix}")
    return [
        getattr(module, f"input_layer{suffix}"),
        *hidden,
        getattr(module, f"output_layer{suffix}"),
    ]


def _to_flat(flattener: Any, layers: list[Any]) -> np.ndarray:
    """Their layers as our flat vector (Flax Dense: kernel = weightᵀ)."""
    import jax

    template = flattener.unravel(np.zeros(flattener.size, np.float32))
    dense = template["params"]["MLP_0"]
    if len(dense) != len(layers):
        raise SystemExit(f"layer count differs: ours {len(dense)}, theirs {len(layers)}")
    tree = {
        "params": {
            "MLP_0": {
                f"dense_{i}": {
                    "kernel": layer.weight.detach().cpu().numpy().T.astype(np.float32),
                    "bias": layer.bias.detach().cpu().numpy().astype(np.float32),
                }
                for i, layer in enumerate(layers)
            }
        }
    }
    for ours, theirs in zip(jax.tree.leaves(template), jax.tree.leaves(tree)):
        if ours.shape != theirs.shape:
            raise SystemExit(f"parameter shape differs: ours {ours.shape}, theirs {theirs.shape}")
    return np.asarray(flattener.ravel(tree))


def their_networks(pair: Pair) -> dict[str, np.ndarray]:
    """Their policy, critics and targets in our flat layout (critics stacked: Q1, Q2)."""
    t, p = pair.theirs, pair.learner
    critic_target = t.critic_target if hasattr(t, "critic_target") else t.critic_target_p

    def critics(module: Any) -> np.ndarray:
        return np.stack([_to_flat(p.critic_flat, _linear_layers(module, s)) for s in ("_1", "_2")])

    return {
        "actor": _to_flat(p.actor_flat, _linear_layers(t.policy_network)),
        "actor_target": _to_flat(p.actor_flat, _linear_layers(t.policy_target)),
        "critic": critics(t.critic_network),
        "critic_target": critics(critic_target),
    }


def their_logits(pair: Pair) -> np.ndarray:
    """The logits of their ω̂_k (HatOmegaNetwork with no hidden layer: input_layer.weight)."""
    return np.stack(
        [h.input_layer.weight.detach().cpu().numpy()[:, 0] for h in pair.theirs.hatomega_list]
    ).astype(np.float32)


def their_omega(pair: Pair) -> np.ndarray:
    import torch

    with torch.no_grad():
        return np.stack(
            [h(pair.theirs.hatomega_input)[0].cpu().numpy() for h in pair.theirs.hatomega_list]
        )


def build_pair(
    official_dir: Path,
    scenario: str,
    algorithm: str,
    seed: int = 0,
    steps: int = 100_000,
    start_steps: int = 10_000,
    noise: str = "fed",
    ours_overrides: dict[str, Any] | None = None,
    critic_bias: float = 0.0,
) -> Pair:
    """Both agents on the same weights. ``critic_bias`` is their own ``network.p_bias`` option
    (utils/network.py 91-99: both critics' output bias set to it, the targets copied after), so
    that Q ≈ critic_bias, the scale of a trained critic (about r / (1 - γ)), where γ weighs on
    the target as it does in training; at their default p_bias = 0, Q ≈ 0.1 and γ barely
    matters."""
    import jax
    import jax.numpy as jnp
    import torch

    from m2td3.algorithms import make_algorithm, preset_hyperparameters
    from m2td3.algorithms.td3 import make_learner
    from m2td3.scenarios.spec import scenario_spec

    torch.set_num_threads(1)
    torch.manual_seed(seed)
    config = official_agent.official_config(
        official_dir, scenario, algorithm, steps, start_steps, seed
    )
    if critic_bias:
        config["network"]["p_bias"] = float(critic_bias)
    if int(config["network"]["hatomega_hidden_num"]) != 0:
        raise SystemExit("their hatomega_hidden_num != 0: ω̂_k is not a plain logit")
    agent_class = official_agent.import_official(official_dir, algorithm)
    spec = scenario_spec(scenario)
    with contextlib.redirect_stdout(io.StringIO()):  # their p_bias branch prints the biases
        theirs = agent_class(
            config,
            spec.obs_dim,
            spec.action_dim,
            spec.omega_dim,
            float(spec.max_action),
            np.random.RandomState(seed),
            torch.device("cpu"),
        )
    net = config["network"]
    hidden = (int(net["policy_hidden_size"]),) * (int(net["policy_hidden_num"]) + 1)
    if (int(net["critic_hidden_size"]),) * (int(net["critic_hidden_num"]) + 1) != hidden:
        raise SystemExit("their policy and critic widths differ; ours share `hidden`")
    algo = config["algorithm"]
    overrides: dict[str, Any] = {
        "start_steps": int(start_steps),
        "batch_size": int(algo["batch_size"]),
        "hidden": hidden,
        "n_candidates": int(net["hatomega_num"]),
    }
    if noise == "zero":
        overrides |= {"target_action_noise": 0.0, "target_omega_std": 0.0}
        theirs.policy_noise = 0.0
        theirs.omega_noise = np.zeros_like(np.asarray(theirs.omega_noise, np.float64))
    hp = preset_hyperparameters("official-code", algorithm).replace(**overrides)
    # Their values for what our preset fixes; a mismatch would make the check meaningless.
    expected = {
        "gamma": algo["gamma"],
        "tau": algo["polyak"],
        "lr_actor": algo["p_lr"],
        "lr_critic": algo["q_lr"],
        "lr_omega": algo["ho_lr"],
        "policy_delay": algo["policy_freq"],
        "target_action_clip": algo["noise_clip_policy_rate"],
        "distance_threshold": algo.get(
            "hatomega_parameter_distance", algo.get("hatomega_distance")
        ),
        "probability_threshold": algo["minimum_prob"],
        "target_omega_clip": algo["noise_clip_omega_rate"] / 2,
    }
    if noise == "fed":
        expected |= {
            "target_action_noise": algo["policy_noise_rate"],
            "target_omega_std": algo["policy_noise_rate"] / 2,  # their omega_noise (× len)
        }
    wrong = {
        k: (getattr(hp, k), v) for k, v in expected.items() if not np.isclose(getattr(hp, k), v)
    }
    if wrong:
        raise SystemExit(f"official-code preset differs from their config (ours, theirs): {wrong}")
    # A deliberate change of ours (to see the check fail), after the consistency check.
    hp = hp.replace(**(ours_overrides or {}))
    ours = make_algorithm(algorithm, spec, hp, steps)
    learner = make_learner(spec, hp, steps, critic_takes_omega=True)
    state = ours.init(jax.random.PRNGKey(seed))
    pair = Pair(algorithm, theirs, ours, learner, state, spec, noise, int(steps))
    nets = pair.state.nets.replace(**{k: jnp.asarray(v) for k, v in their_networks(pair).items()})
    candidates = pair.state.candidates.replace(logits=jnp.asarray(their_logits(pair)))
    pair.state = pair.state.replace(nets=nets, candidates=candidates)
    return pair


# -- the mini-batches ----------------------------------------------------------------------------
def make_batches(spec: Any, n: int, batch_size: int, seed: int = 0) -> np.ndarray:
    """(n, batch_size, row) float32 rows in our transition layout, drawn once."""
    from m2td3.algorithms.base import transition_layout

    rng = np.random.default_rng(seed)
    layout = transition_layout(spec)
    width = max(cut.stop for cut in layout.values())
    rows = np.zeros((n, batch_size, width), np.float32)
    shape = (n, batch_size)
    rows[..., layout["obs"]] = rng.normal(size=(*shape, spec.obs_dim))
    rows[..., layout["next_obs"]] = rng.normal(size=(*shape, spec.obs_dim))
    bound = 1.5 * float(spec.max_action)  # unclipped behaviour actions: ~1/3 outside A
    rows[..., layout["action"]] = rng.uniform(-bound, bound, size=(*shape, spec.action_dim))
    rows[..., layout["reward"]] = rng.normal(size=(*shape, 1))
    rows[..., layout["terminated"]] = (rng.random((*shape, 1)) < 0.1).astype(np.float32)
    low, high = np.asarray(spec.omega_low), np.asarray(spec.omega_high)
    rows[..., layout["omega"]] = rng.uniform(low, high, size=(*shape, spec.omega_dim))
    return rows


def _their_batch(spec: Any, rows: np.ndarray):
    import torch

    from m2td3.algorithms.base import transition_layout

    layout = transition_layout(spec)

    def column(name: str) -> Any:
        return torch.tensor(rows[:, layout[name]], dtype=torch.float)

    not_done = 1.0 - column("terminated")
    return (
        column("obs"),
        column("action"),
        column("next_obs"),
        column("reward"),
        not_done,
        column("omega"),
    )


def _our_target_normals(pair: Pair, batch_size: int) -> tuple[np.ndarray, np.ndarray]:
    """The standard normals our next update scales into its target noises (see the docstring)."""
    import jax

    _, k_critic, _ = jax.random.split(pair.state.key, 3)
    k_action, k_omega = jax.random.split(k_critic)
    action = jax.random.normal(k_action, (batch_size, pair.spec.action_dim))
    omega = jax.random.normal(k_omega, (batch_size, pair.spec.omega_dim))
    return np.asarray(action), np.asarray(omega)


@contextlib.contextmanager
def _fed_randn_like(normals: list[np.ndarray]):
    """Their ``torch.randn_like`` calls return ``normals`` in order (then the real one)."""
    import torch

    queue = list(normals)
    original = torch.randn_like

    def fed(tensor: Any, *args: Any, **kwargs: Any) -> Any:
        if not queue:
            return original(tensor, *args, **kwargs)
        value = queue.pop(0)
        if tuple(value.shape) != tuple(tensor.shape):
            raise SystemExit(f"noise shape {value.shape} is not their {tuple(tensor.shape)}")
        return torch.tensor(value, dtype=tensor.dtype)

    torch.randn_like = fed
    try:
        yield queue
    finally:
        torch.randn_like = original


# -- one update and its comparison ---------------------------------------------------------------
def _their_means(pair: Pair, state_batch: Any) -> tuple[np.ndarray, np.ndarray]:
    """mean_i Q1(s_i, μ(s_i), ω̂_k) for every k, as their _update_actor computes them, and
    mean_i |Q1| (the scale the float32 rounding of the mean is relative to)."""
    import torch

    t = pair.theirs
    with torch.no_grad():
        action = t.policy_network(state_batch)
        q = [
            t.critic_network.Q1(state_batch, action, h(t.hatomega_input_batch))
            for h in t.hatomega_list
        ]
        return np.array([v.mean().item() for v in q]), np.array([v.abs().mean().item() for v in q])


def _differences(pair: Pair) -> dict[str, Any]:
    """max |Δ| ours − theirs per network, and its bulk (median, 90th percentile of |Δ|)."""
    import jax

    from m2td3.algorithms.m2td3 import candidate_omega

    ours = jax.device_get(pair.state)
    theirs = their_networks(pair)
    row: dict[str, Any] = {}
    for name in NETWORKS:
        a = np.asarray(getattr(ours.nets, name))
        delta = np.abs(a - theirs[name])
        if name == "critic":  # the two critics separately, as asked
            row["critic1"], row["critic2"] = float(delta[0].max()), float(delta[1].max())
        else:
            row[name] = float(delta.max())
        for q in BULK:
            row[f"{name}_q{q}"] = float(np.percentile(delta, q))
    length = np.asarray(pair.spec.omega_high) - np.asarray(pair.spec.omega_low)
    omega = np.asarray(candidate_omega(pair.learner, ours.candidates.logits), np.float64)
    row["omega"] = float((np.abs(omega - their_omega(pair)) / length).max())
    row["p"] = float(
        np.abs(np.asarray(ours.candidates.probs, np.float64) - their_probs(pair)).max()
    )
    return row


def their_probs(pair: Pair) -> np.ndarray:
    return np.asarray(pair.theirs.hatomega_prob, np.float64)


@contextlib.contextmanager
def _recorded_mse(losses: list[float]):
    """Their ``F.mse_loss`` calls (the two critics' losses, _update_critic) recorded."""
    import torch.nn.functional as F

    original = F.mse_loss

    def recording(*args: Any, **kwargs: Any) -> Any:
        value = original(*args, **kwargs)
        losses.append(float(value.item()))
        return value

    F.mse_loss = recording
    try:
        yield
    finally:
        F.mse_loss = original


def their_sigma(pair: Pair) -> np.ndarray:
    """Their Σ_ω (omega_std, ω units), which SoftM2TD3 lowers in every train() call (D2)."""
    return np.asarray(pair.theirs.omega_std, np.float64)


def our_sigma(pair: Pair, step: int) -> np.ndarray:
    """Our Σ_ω (ω units) for an episode starting at ``step``, as ``episode_omega`` computes it."""
    from m2td3.algorithms.base import omega_std_fraction

    length = np.asarray(pair.spec.omega_high) - np.asarray(pair.spec.omega_low)
    hp = pair.algorithm.hp
    return float(omega_std_fraction(hp, step, pair.algorithm_steps)) * length


def _relative(ours: float, theirs: float) -> float:
    return abs(ours - theirs) / max(abs(theirs), 1e-12)


def one_update(pair: Pair, rows: np.ndarray, step: int, length: int) -> dict[str, Any]:
    import jax

    t = pair.theirs
    batch = _their_batch(pair.spec, rows)
    recorded: dict[str, Any] = {}
    update_prob, update_actor = t._update_hatomega_prob, t._update_actor

    def record_prob(index: int) -> None:
        recorded["worst"] = int(index)
        update_prob(index)

    def record_actor(state_batch: Any) -> None:
        recorded["means"], recorded["scales"] = _their_means(pair, state_batch)
        recorded["probs"] = their_probs(pair).copy()  # before their frequency update
        update_actor(state_batch)

    t._buffer2batch = lambda: batch
    t._update_hatomega_prob, t._update_actor = record_prob, record_actor
    t.set_current_episode_len(length)
    normals = list(_our_target_normals(pair, rows.shape[0])) if pair.noise == "fed" else []
    losses: list[float] = []
    try:
        with _fed_randn_like(normals) as left, _recorded_mse(losses):
            t.train(step)
        if left:
            raise SystemExit("their update did not draw the two target noises it should")
    finally:
        del t._buffer2batch, t._update_hatomega_prob, t._update_actor
    if len(losses) != 2:
        raise SystemExit(f"their critic update computed {len(losses)} MSE losses, not 2")
    pair.state, out = pair.algorithm.update(pair.state, rows, np.int32(step), np.int32(length))
    out = jax.device_get(out)
    row: dict[str, Any] = {"step": step, "length": length, **_differences(pair)}
    row["critic_loss"] = _relative(float(out["critic_loss"]), sum(losses))
    # Σ_ω after their train(step) is what their next episode start draws with; ours for an
    # episode starting at the next step (both count steps alike here, see the docstring).
    length_omega = np.asarray(pair.spec.omega_high) - np.asarray(pair.spec.omega_low)
    row["sigma"] = float(
        np.max(np.abs(our_sigma(pair, step + 1) - their_sigma(pair)) / length_omega)
    )
    actor_update = step % pair.algorithm.hp.policy_delay == 0
    row["actor_update"] = actor_update
    if actor_update:
        cand = jax.device_get(pair.state.candidates)
        means = recorded["means"]
        lowest = np.sort(means)[:2]
        soft = pair.algorithm_name == "soft-m2td3"
        weights = recorded["probs"] if soft else np.eye(len(means))[recorded["worst"]]
        their_objective = float(np.dot(weights, means))
        scale = float(np.dot(weights, recorded["scales"]))  # mean |Q| of what is averaged
        row |= {
            "worst_ours": int(cand.worst),
            "worst_theirs": recorded["worst"],
            "worst_agree": int(cand.worst) == recorded["worst"],
            "tie_gap": float((lowest[1] - lowest[0]) / max(abs(lowest[0]), 1e-12)),
            "means": float(np.abs(np.asarray(cand.objective, np.float64) - means).max()),
            "actor_loss": abs(-float(out["actor_loss"]) - their_objective) / max(scale, 1e-12),
        }
    return row


# -- episode starts: the candidate refresh -------------------------------------------------------
def _set_candidates(pair: Pair, logits: np.ndarray, probs: np.ndarray) -> None:
    import jax.numpy as jnp
    import torch

    logits = np.asarray(logits, np.float32)
    probs = np.asarray(probs, np.float32)
    for k, h in enumerate(pair.theirs.hatomega_list):
        with torch.no_grad():
            h.input_layer.weight.data[:, 0] = torch.tensor(logits[k])
    pair.theirs.hatomega_prob = [float(p) for p in probs]
    cand = pair.state.candidates.replace(logits=jnp.asarray(logits), probs=jnp.asarray(probs))
    pair.state = pair.state.replace(candidates=cand)


def episode_start(pair: Pair) -> dict[str, Any]:
    """Their get_omega() (refresh, normalise p, pick one) and our on_episode_start (refresh,
    normalise p); then their new candidates are copied into ours."""
    import jax

    t = pair.theirs
    before_objects = list(t.hatomega_list)
    before_logits = np.asarray(jax.device_get(pair.state.candidates.logits))
    t.get_omega()
    theirs_refreshed = [k for k, h in enumerate(t.hatomega_list) if h is not before_objects[k]]
    pair.state = pair.algorithm.on_episode_start(pair.state)
    cand = jax.device_get(pair.state.candidates)
    changed = np.any(np.asarray(cand.logits) != before_logits, axis=1)
    ours_refreshed = [int(k) for k in np.flatnonzero(changed)]
    row = {
        "refreshed_theirs": theirs_refreshed,
        "refreshed_ours": ours_refreshed,
        "refresh_agree": theirs_refreshed == ours_refreshed,
        "p_theirs": their_probs(pair).tolist(),
        "p_ours": np.asarray(cand.probs, np.float64).tolist(),
        "p": float(np.abs(np.asarray(cand.probs, np.float64) - their_probs(pair)).max()),
    }
    # Their fresh draws (their random stream) into ours; our refreshed rows keep their fresh Adam.
    logits = np.where(changed[:, None], their_logits(pair), np.asarray(cand.logits))
    pair.state = pair.state.replace(candidates=cand_with(pair.state, logits))
    return row


def cand_with(state: Any, logits: np.ndarray) -> Any:
    import jax.numpy as jnp

    return state.candidates.replace(logits=jnp.asarray(logits, jnp.float32))


def make_tie(pair: Pair, rows: np.ndarray, step: int, length: int) -> dict[str, Any]:
    """Make two candidates bit-identical in both agents (each keeps its own Adam state), so that
    the next actor update (update ``step``, on ``rows``) sees an exact tie for the lowest mean.
    A trial of our update on a copy of the state says which candidate k* will be the worst
    there (the critic step before it does not read the candidates); k* is copied onto another
    index j, the runner-up first. Their means of two identical candidates are always equal (one
    forward pass each); ours are not always: our N candidates go through one batched
    computation, and two identical candidates can come out an ulp apart. So each j is tried
    (our update on a copy again) until ours are equal too; if none is, no tie is made (this
    update cannot test the tie-break) and ``tied`` is empty. k' is then the tie-break
    (official: the last of the two), and the next episode start finds the pair at distance 0
    (the first of it refreshed)."""
    import jax
    import torch

    def trial(logits: np.ndarray) -> np.ndarray:
        state = jax.tree.map(lambda leaf: leaf.copy(), pair.state)  # update() donates its state
        state = state.replace(candidates=cand_with(state, logits))
        after, _ = pair.algorithm.update(state, rows, np.int32(step), np.int32(length))
        return np.asarray(jax.device_get(after.candidates.objective))

    logits = np.asarray(jax.device_get(pair.state.candidates.logits)).copy()
    order = [int(k) for k in np.argsort(trial(logits), kind="stable")]
    worst, choice = order[0], None
    for other in order[1:]:
        tied = logits.copy()
        tied[other] = logits[worst]
        means = trial(tied)
        if means[other] == means[worst] == means.min():
            choice = other
            break
    if choice is None:  # no tie ours computes exactly here: nothing to test, nothing changed
        return {"tied": [], "exact_in_ours": False}
    logits[choice] = logits[worst]
    with torch.no_grad():
        weight = pair.theirs.hatomega_list[choice].input_layer.weight
        weight.data[:, 0] = torch.tensor(logits[worst])
    pair.state = pair.state.replace(candidates=cand_with(pair.state, logits))
    return {"tied": sorted((worst, choice)), "exact_in_ours": True}


def omega_logits(spec: Any, omega: np.ndarray) -> np.ndarray:
    """float32 logits whose ω̂ = l + len·sigmoid(logit) is ``omega``."""
    low, high = np.asarray(spec.omega_low), np.asarray(spec.omega_high)
    fraction = (np.asarray(omega, np.float64) - low) / (high - low)
    return np.log(fraction / (1.0 - fraction)).astype(np.float32)


def refresh_cases(spec: Any) -> list[tuple[str, np.ndarray, np.ndarray, list[int]]]:
    """(name, ω̂ (N, d), p, the indices the official rule refreshes), for a 1-D or wider Ω: the
    cases lie along the first dimension of Ω, the other dimensions at their midpoints."""
    low, high = np.asarray(spec.omega_low, np.float64), np.asarray(spec.omega_high, np.float64)
    length = high[0] - low[0]

    def at(*fractions: float, apart: tuple[tuple[int, float], ...] = ()) -> np.ndarray:
        omega = np.tile((low + high) / 2, (len(fractions), 1))
        omega[:, 0] = low[0] + np.asarray(fractions) * length
        for k, offset in apart:  # ω̂_k placed ``offset`` (ω units, L1 = |Δ| in one dim) after k-1
            omega[k, 0] = omega[k - 1, 0] + offset
        return omega

    uniform = np.full(5, 0.2)
    spread = (0.05, 0.25, 0.45, 0.65, 0.85)
    return [
        ("well apart, p uniform", at(*spread), uniform, []),
        ("close pair (0, 1)", at(*spread, apart=((1, 0.05),)), uniform, [0]),
        (
            "distances 0.0999 and 0.1001",
            at(*spread, apart=((1, 0.0999), (3, 0.1001))),
            uniform,
            [0],
        ),
        ("three mutually close", at(*spread, apart=((1, 0.03), (2, 0.03))), uniform, [0, 1]),
        ("p below threshold", at(*spread), np.array([0.04, 0.3, 0.3, 0.3, 0.06]), [0]),
        (
            "p 0.0499 and 0.0501",
            at(*spread),
            np.array([0.0499, 0.0501, 0.3, 0.3, 0.3]),
            [0],
        ),
        (
            "close pair and low p",
            at(*spread, apart=((1, 0.02),)),
            np.array([0.01, 0.01, 0.3, 0.3, 0.38]),
            [0, 1],
        ),
        (
            "close pair, then a cascade of low p",
            at(*spread, apart=((1, 0.02),)),
            np.array([0.01, 0.02, 0.02, 0.02, 0.93]),
            [0, 1, 2, 3],
        ),
    ]


def run_refresh_cases(pair: Pair) -> list[dict[str, Any]]:
    rows = []
    for name, omega, probs, expected in refresh_cases(pair.spec):
        _set_candidates(pair, omega_logits(pair.spec, omega), probs)
        distances = np.abs(their_omega(pair)[:, None] - their_omega(pair)[None]).sum(-1)
        row = {"case": name, "expected": expected, **episode_start(pair)}
        row["min_distance"] = float(distances[np.triu_indices(len(omega), 1)].min())
        row["as_expected"] = row["refreshed_theirs"] == expected
        rows.append(row)
    return rows


# -- the whole check -----------------------------------------------------------------------------
def judge_update(row: dict[str, Any], lr: float, updates: int) -> list[str]:
    """What in an update's row exceeds float32 drift (``updates``: how many were made so far)."""
    bad = []
    limit = ADAM_STEP * lr * updates
    for name in ("actor", "critic1", "critic2", "actor_target", "critic_target"):
        if row[name] > limit:
            bad.append(f"{name} max|Δ| {row[name]:.2e} > {limit:.1e}")
    for name in NETWORKS:
        for q, limit in BULK.items():
            if row[f"{name}_q{q}"] > limit:
                bad.append(
                    f"{name}: {q}th percentile of |Δ| {row[f'{name}_q{q}']:.1e} > {limit:.0e}"
                )
    if row["omega"] > OMEGA_ABS:
        bad.append(f"ω̂ max|Δ|/len {row['omega']:.2e} > {OMEGA_ABS:.0e}")
    if row["p"] > PROB_ABS:
        bad.append(f"p max|Δ| {row['p']:.2e} > {PROB_ABS:.0e}")
    if not row["critic_loss"] <= LOSS_REL:  # (a NaN fails too)
        bad.append(f"critic loss |Δ|/|theirs| {row['critic_loss']:.1e} > {LOSS_REL:.0e}")
    if not row["sigma"] <= SIGMA_ABS:
        bad.append(f"Σ_ω |Δ|/len {row['sigma']:.1e} > {SIGMA_ABS:.0e}")
    if row.get("actor_update") and not row["worst_agree"]:
        tie = " (a float32 near-tie)" if row["tie_gap"] <= TIE_REL else ""
        tie = " (an exact tie, broken differently)" if row["tie_gap"] == 0.0 else tie
        bad.append(f"worst candidate ours {row['worst_ours']} theirs {row['worst_theirs']}{tie}")
    return bad


def episode_length(i: int, episode_every: int, lengths: str) -> int:
    """T_last seen by update i: ``"episodes"`` (``EPISODE_LENGTHS``, per episode) or
    ``"cycle"`` (``LENGTHS``, per update: issue 21's schedule)."""
    if lengths == "cycle":
        return LENGTHS[i % len(LENGTHS)]
    if lengths != "episodes":
        raise SystemExit(f"lengths: 'episodes' or 'cycle', got {lengths!r}")
    episode = i // episode_every if episode_every else 0
    return EPISODE_LENGTHS[episode % len(EPISODE_LENGTHS)]


def check_updates(
    official_dir: Path,
    scenario: str,
    algorithm: str,
    updates: int,
    seed: int = 0,
    start_steps: int = 10_000,
    steps: int = 100_000,
    episode_every: int = 10,
    noise: str = "fed",
    ours_overrides: dict[str, Any] | None = None,
    *,
    lengths: str = "episodes",
    ties: tuple[int, ...] = (),
    critic_bias: float = 0.0,
    perturb: Callable[[Pair], None] | None = None,
    stop_at_first: bool = False,
    cases: bool = True,
) -> dict[str, Any]:
    """N updates of both agents on the same mini-batches; the result's ``ok`` is the verdict.

    ``lengths``, ``ties`` and ``critic_bias``: the schedule (``episode_length``, ``make_tie``,
    ``build_pair``). ``perturb(pair)`` changes our side after the build (a deliberate
    difference, as ``ours_overrides`` for hyperparameters); ``stop_at_first`` ends the run at
    the first failure (``first_red``: the update it happened at); ``cases=False`` skips the
    constructed refresh cases."""
    pair = build_pair(
        official_dir, scenario, algorithm, seed, steps, start_steps, noise, ours_overrides,
        critic_bias,
    )  # fmt: skip
    if perturb is not None:
        perturb(pair)
    batches = make_batches(pair.spec, updates, pair.algorithm.hp.batch_size, seed)
    rows, refreshes, failures, tied = [], [], [], []
    first_red: int | None = None
    for i in range(updates):
        if episode_every and i and i % episode_every == 0:
            refresh = {"before_update": i, **episode_start(pair)}
            refreshes.append(refresh)
            if not refresh["refresh_agree"] or refresh["p"] > PROB_ABS:
                failures.append(f"episode start before update {i}: {refresh}")
                first_red = i
                break
        length = episode_length(i, episode_every, lengths)
        if i in ties:
            if (start_steps + i) % pair.algorithm.hp.policy_delay:
                raise SystemExit(f"ties: update {i} is not an actor update")
            tie = make_tie(pair, batches[i], start_steps + i, length)
            tied.append({"before_update": i, **tie})
        row = one_update(pair, batches[i], start_steps + i, length)
        rows.append(row)
        lr = max(pair.algorithm.hp.lr_actor, pair.algorithm.hp.lr_critic)
        bad = judge_update(row, lr, i + 1)
        if bad:
            failures.append(f"update {i} (step {row['step']}): " + "; ".join(bad))
            first_red = i if first_red is None else first_red
            if stop_at_first or (row.get("actor_update") and not row["worst_agree"]):
                break  # (a k' disagreement: the two runs now follow different candidates)
    case_rows = run_refresh_cases(pair) if cases and not (stop_at_first and failures) else []
    for case in case_rows:
        if not case["refresh_agree"] or case["p"] > PROB_ABS or not case["as_expected"]:
            failures.append(f"refresh case {case['case']!r}: {case}")
    result = summarise(algorithm, scenario, rows, refreshes, case_rows, failures, noise)
    result |= {
        "ours_overrides": dict(ours_overrides or {}),
        "first_red": first_red,
        "schedule": {
            "lengths": lengths,
            "episode_every": episode_every,
            "episode_lengths": EPISODE_LENGTHS if lengths == "episodes" else LENGTHS,
            "ties": list(ties),
            "critic_bias": critic_bias,
            "start_steps": start_steps,
            "steps": steps,
        },
        "ties": tied,
        "exact_ties": sum(1 for r in rows if r.get("actor_update") and r["tie_gap"] == 0.0),
    }
    return result


def summarise(algorithm, scenario, rows, refreshes, cases, failures, noise) -> dict[str, Any]:
    columns = ("actor", "critic1", "critic2", "actor_target", "critic_target", "omega", "p")
    worst = {c: max((r[c] for r in rows), default=0.0) for c in columns}
    for c in ("critic_loss", "actor_loss", "sigma"):
        worst[c] = max((r[c] for r in rows if c in r), default=0.0)
    for n in NETWORKS:
        for q in BULK:
            worst[f"{n}_q{q}"] = max((r[f"{n}_q{q}"] for r in rows), default=0.0)
    actor_rows = [r for r in rows if r.get("actor_update")]
    return {
        "algorithm": algorithm,
        "scenario": scenario,
        "noise": noise,
        "updates": len(rows),
        "actor_updates": len(actor_rows),
        "worst_agree": sum(r["worst_agree"] for r in actor_rows),
        "min_tie_gap": min((r["tie_gap"] for r in actor_rows), default=None),
        "episode_starts": len(refreshes),
        "refreshed": sum(len(r["refreshed_theirs"]) for r in refreshes),
        "refresh_cases_agree": sum(c["refresh_agree"] and c["p"] <= PROB_ABS for c in cases),
        "refresh_cases": len(cases),
        "max": worst,
        "last": {c: rows[-1][c] for c in columns} if rows else {},
        "tolerance": {
            "param_abs_per_update_lr": ADAM_STEP,
            "bulk_percentile_limits": BULK,
            "omega_abs_per_len": OMEGA_ABS,
            "p_abs": PROB_ABS,
            "tie_rel": TIE_REL,
            "loss_rel": LOSS_REL,
            "sigma_abs_per_len": SIGMA_ABS,
        },
        "failures": failures,
        "ok": not failures,
        "rows": rows,
        "refreshes": refreshes,
        "cases": cases,
    }


def table(result: dict[str, Any]) -> str:
    head = (
        "| update | step | T | actor | critic 1 | critic 2 | target actor | target critics "
        "| ω̂/len | p | critic loss (rel) | actor objective (rel) | Σ_ω/len | worst ours/theirs |"
    )
    lines = [head, "|" + "---|" * 14]
    for i, r in enumerate(result["rows"]):
        worst = f"{r['worst_ours']}/{r['worst_theirs']}" if r.get("actor_update") else "–"
        if r.get("actor_update") and not r["worst_agree"]:
            worst += " ✗"
        cells = [
            f"{r[c]:.1e}"
            for c in ("actor", "critic1", "critic2", "actor_target", "critic_target", "omega", "p")
        ]
        cells += [f"{r[c]:.1e}" if c in r else "–" for c in ("critic_loss", "actor_loss", "sigma")]
        lines.append(
            f"| {i} | {r['step']} | {r['length']} | " + " | ".join(cells) + f" | {worst} |"
        )
    lines += ["", "| episode start before update | refreshed ours | theirs | p max abs diff |"]
    lines.append("|---|---|---|---|")
    for r in result["refreshes"]:
        lines.append(
            f"| {r['before_update']} | {r['refreshed_ours']} | {r['refreshed_theirs']} "
            f"| {r['p']:.1e} |"
        )
    lines += ["", "| refresh case | min distance | refreshed ours | theirs | p max abs diff |"]
    lines.append("|---|---|---|---|---|")
    for c in result["cases"]:
        lines.append(
            f"| {c['case']} | {c['min_distance']:.4f} | {c['refreshed_ours']} | "
            f"{c['refreshed_theirs']} | {c['p']:.1e} |"
        )
    m = result["max"]
    lines += [
        "",
        f"{result['algorithm']} on {result['scenario']}, {result['updates']} updates "
        f"({result['actor_updates']} actor updates, worst candidate agreed in "
        f"{result['worst_agree']}), {result['episode_starts']} episode starts "
        f"({result['refreshed']} candidates refreshed), refresh cases agreeing "
        f"{result['refresh_cases_agree']}/{result['refresh_cases']}; "
        f"target noise {result['noise']}",
        "max over updates: "
        + ", ".join(f"{k} {m[k]:.1e}" for k in ("actor", "critic1", "critic2", "actor_target"))
        + f", critic_target {m['critic_target']:.1e}, ω̂/len {m['omega']:.1e}, p {m['p']:.1e}, "
        + f"critic loss (rel) {m['critic_loss']:.1e}, actor objective (rel) "
        + f"{m['actor_loss']:.1e}, Σ_ω/len {m['sigma']:.1e}; "
        + "; median / 90th percentile of |Δ|: "
        + ", ".join(f"{n} {m[f'{n}_q50']:.0e} / {m[f'{n}_q90']:.0e}" for n in NETWORKS),
        "verdict: " + ("within float32 drift" if result["ok"] else "; ".join(result["failures"])),
    ]
    return "\n".join(lines)
