"""What every learner shares: hyperparameters, the environment description it needs, the
mini-batch, the learner state, and the :class:`Algorithm` record of pure functions.

No learner opens an environment, a file or a logger (DESIGN.md boundaries).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Literal

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct
from jax.typing import ArrayLike

from m2td3.errors import M2TD3Error
from m2td3.scenarios.spec import EnvSpec  # made on the env side: shapes, action bound, Ω

#: Fields added after run folders already existed, with the value that reproduces how those runs
#: were trained; an older config.json without them still loads, resumes and evaluates.
ADDED_LATER: dict[str, Any] = {
    # RARL-TRPO's step settings, fixed in code before they were hyperparameters (same values).
    "trpo_max_kl": 0.01,
    "trpo_cg_iterations": 10,
    "trpo_cg_damping": 0.1,
    "trpo_backtrack_steps": 10,
    "trpo_backtrack_ratio": 0.5,
    "trpo_gae_lambda": 0.97,
    "trpo_value_lr": 1e-3,
    "trpo_value_epochs": 5,
    "trpo_value_batch": 256,
    "trpo_init_log_std": -0.5,
    "action_noise_shared": False,
    "reset_seed": "per_episode",
    "worst_ties_to_last": False,
    "candidate_odds_floor": False,
}


@dataclass(frozen=True)
class Hyperparameters:
    """Every learning hyperparameter, with the defaults of the ``paper`` preset (SPEC §3).

    Action noises are in units of ``max_action`` (TD3's convention: 0.1·max_action = 0.05·len_A);
    ω noises are in units of each dimension's interval length ``len = u - l``.
    """

    gamma: float = 0.99
    tau: float = 0.005
    lr_actor: float = 3e-4
    lr_critic: float = 3e-4
    lr_omega: float = 3e-4
    batch_size: int = 100
    buffer_size: int = 1_000_000
    policy_delay: int = 2
    start_steps: int = 100_000
    hidden: tuple[int, ...] = (256, 256)
    n_critics: int = 2  # 2: TD3's clipped double Q; 1: DDPG
    # Behaviour and target-smoothing noise of the action (× max_action).
    action_noise: float = 0.1
    target_action_noise: float = 0.2
    target_action_clip: float = 0.5
    # Worst-case candidates (M2TD3 family).
    n_candidates: int = 5
    distance_threshold: float = 0.1
    probability_threshold: float = 0.05
    # Behaviour ω noise Σ_ω (× len): linear from start to end over decay_fraction of the run.
    omega_std_start: float = 0.5
    omega_std_end: float = 0.05
    omega_std_decay_fraction: float = 0.5
    # Where the decay starts: step 0 (paper) or the end of the warm-up T_rand (official SoftM2TD3).
    omega_std_decay_from: Literal["run_start", "warmup_end"] = "run_start"
    # Target ω noise: target_omega_std_factor · Σ_ω, or a constant fraction if target_omega_std.
    target_omega_std_factor: float = 2.0
    target_omega_std: float | None = None
    target_omega_clip: float = 0.25
    # Where the official code differs (see presets.OFFICIAL_CODE).
    refresh_at: Literal["actor_update", "episode_start"] = "actor_update"
    refreshed_probability: Literal["uniform", "mean_of_others"] = "uniform"
    timeout_is_terminal: bool = False
    # False (official code, D1): no learning of any kind (critic, actor, candidates, refresh, p)
    # while t <= T_rand; True (paper): updates start with the first full mini-batch.
    learn_during_warmup: bool = True
    # False (official code, D7): the replay buffer keeps μ(s) + noise unclipped (the env gets the
    # clipped action); True (paper): the clipped action is stored.
    store_clipped_action: bool = True
    # True (official code, D8): one scalar noise draw is added to every action dimension; False
    # (paper, TD3): each dimension draws its own.
    action_noise_shared: bool = False
    # How each training episode's env reset is seeded: from (run seed, episode index), or with the
    # run seed itself, so every episode starts from the same state (official code, D9).
    reset_seed: Literal["per_episode", "run_seed"] = "per_episode"
    # True (official code, m2td3.py 403: ``>=`` over k in order): equal candidate means make the
    # last of them the worst k'; False (paper, argmin): the first.
    worst_ties_to_last: bool = False
    # True (official code, utils/network.py 182-187): a candidate drawn from U(Ω) starts at the
    # logit log(max(odds, 1e-5)), i.e. no lower than log(1e-5); False: the logit of the fraction
    # clipped to [1e-6, 1 - 1e-6].
    candidate_odds_floor: bool = False
    # How ω enters the critic: raw ω (paper and official code) or Ω mapped onto [-1, 1]^d.
    omega_input: Literal["raw", "normalized"] = "raw"
    # M3DDPG: the target's min over ω' is one normalised gradient step of this size (× len).
    adversary_step: float = 0.1
    # DR: draw ω at every step instead of every episode (random forces, Appendix J).
    omega_per_step: bool = False
    # RARL: protagonist and adversary learn in alternating phases of this many env steps.
    rarl_phase_steps: int = 10_000
    # RARL (TRPO): environment steps (whole episodes, at least this many) per TRPO iteration.
    trpo_batch_steps: int = 5_000
    # RARL (TRPO): the TRPO step of each player (Schulman et al. 2015; rllab's defaults, as RARL).
    trpo_max_kl: float = 0.01  # the KL bound of one step
    trpo_cg_iterations: int = 10  # conjugate-gradient iterations for F⁻¹g
    trpo_cg_damping: float = 0.1  # F + damping·I
    trpo_backtrack_steps: int = 10  # line-search halvings
    trpo_backtrack_ratio: float = 0.5
    trpo_gae_lambda: float = 0.97  # GAE(γ, λ)
    trpo_value_lr: float = 1e-3  # the value baseline's Adam
    trpo_value_epochs: int = 5
    trpo_value_batch: int = 256
    trpo_init_log_std: float = -0.5  # the Gaussian policy's initial log σ

    def __post_init__(self) -> None:
        """Every value checked once, here: a bad hyperparameter never reaches a run folder."""
        kinds = {f.name: f.default for f in dataclasses.fields(self)}
        for name, default in kinds.items():
            value = getattr(self, name)
            if isinstance(default, bool):
                if not isinstance(value, bool):
                    raise M2TD3Error(f"hyperparameter {name} must be true or false, got {value!r}")
            elif isinstance(default, int):
                if isinstance(value, bool) or not isinstance(value, int | np.integer):
                    raise M2TD3Error(f"hyperparameter {name} must be an integer, got {value!r}")
            elif default is None or isinstance(default, float):
                if value is None and default is None:
                    continue
                if isinstance(value, bool) or not isinstance(value, int | float | np.floating):
                    raise M2TD3Error(f"hyperparameter {name} must be a number, got {value!r}")
                if not math.isfinite(value):
                    raise M2TD3Error(f"hyperparameter {name} must be finite, got {value!r}")
        at_least_one = (
            "batch_size",
            "buffer_size",
            "policy_delay",
            "n_candidates",
            "n_critics",
            "rarl_phase_steps",
            "trpo_batch_steps",
            "trpo_cg_iterations",
            "trpo_backtrack_steps",
            "trpo_value_epochs",
            "trpo_value_batch",
        )
        for name in at_least_one:
            if getattr(self, name) < 1:
                raise M2TD3Error(f"hyperparameter {name} must be >= 1, got {getattr(self, name)}")
        if self.start_steps < 0:
            raise M2TD3Error(f"hyperparameter start_steps must be >= 0, got {self.start_steps}")
        if (
            not isinstance(self.hidden, tuple | list)
            or not self.hidden
            or any(
                isinstance(w, bool) or not isinstance(w, int | np.integer) or w < 1
                for w in self.hidden
            )
        ):
            shown = (
                ",".join(map(str, self.hidden)) or "nothing"
                if isinstance(self.hidden, tuple | list)
                else repr(self.hidden)
            )
            raise M2TD3Error(
                "hyperparameter hidden must be layer widths >= 1 such as (256, 256) (a tuple; "
                f"256,256 on the command line); got {shown}"
            )
        for name in ("lr_actor", "lr_critic", "lr_omega", "trpo_max_kl", "trpo_value_lr"):
            if getattr(self, name) <= 0:
                raise M2TD3Error(f"hyperparameter {name} must be > 0, got {getattr(self, name)}")
        non_negative = (
            "action_noise",
            "target_action_noise",
            "target_action_clip",
            "distance_threshold",
            "omega_std_start",
            "omega_std_end",
            "target_omega_std_factor",
            "target_omega_std",
            "target_omega_clip",
            "adversary_step",
            "trpo_cg_damping",
        )
        for name in non_negative:
            value = getattr(self, name)
            if value is not None and value < 0:
                raise M2TD3Error(f"hyperparameter {name} must be >= 0, got {value}")
        for name in (
            "probability_threshold",
            "omega_std_decay_fraction",
            "gamma",
            "trpo_backtrack_ratio",
            "trpo_gae_lambda",
        ):
            if not 0.0 <= getattr(self, name) <= 1.0:
                raise M2TD3Error(
                    f"hyperparameter {name} must lie in [0, 1], got {getattr(self, name)}"
                )
        if not 0.0 < self.tau <= 1.0:
            raise M2TD3Error(f"hyperparameter tau must lie in (0, 1], got {self.tau}")
        choices = {
            "omega_std_decay_from": ("run_start", "warmup_end"),
            "omega_input": ("raw", "normalized"),
            "refresh_at": ("actor_update", "episode_start"),
            "refreshed_probability": ("uniform", "mean_of_others"),
            "reset_seed": ("per_episode", "run_seed"),
        }
        for name, allowed in choices.items():
            if getattr(self, name) not in allowed:
                raise M2TD3Error(
                    f"hyperparameter {name} must be one of {', '.join(allowed)}; "
                    f"got {getattr(self, name)!r}"
                )

    @classmethod
    def from_json(cls, data: dict[str, Any]) -> Hyperparameters:
        """The hyperparameters of a saved config: every field present, no unknown one."""
        names = set(cls.field_names())
        data = {**ADDED_LATER, **data}
        missing, unknown = sorted(names - set(data)), sorted(set(data) - names)
        if missing or unknown:
            parts = [f"missing {', '.join(missing)}"] if missing else []
            parts += [f"unknown {', '.join(unknown)}"] if unknown else []
            raise M2TD3Error(f"hyperparameters: {'; '.join(parts)}")
        return cls(**data)

    @classmethod
    def field_names(cls) -> list[str]:
        return [f.name for f in dataclasses.fields(cls)]

    @classmethod
    def parse(cls, assignment: str) -> tuple[str, Any]:
        """Parse ``name=value`` from the command line into a typed (name, value) pair."""
        name, sep, text = assignment.partition("=")
        name, text = name.strip(), text.strip()
        defaults = {f.name: f.default for f in dataclasses.fields(cls)}
        if not sep or name not in defaults:
            raise M2TD3Error(
                f"--set expects name=value with name one of: {', '.join(defaults)}; "
                f"got {assignment!r}"
            )
        default = defaults[name]
        try:
            if isinstance(default, bool):
                if text.lower() not in ("true", "false", "1", "0"):
                    raise ValueError(text)
                return name, text.lower() in ("true", "1")
            if isinstance(default, int):
                return name, int(text)
            if isinstance(default, tuple):
                return name, tuple(int(v) for v in text.split(",") if v)
            if default is None or isinstance(default, float):
                return name, None if text.lower() == "none" else float(text)
            return name, text
        except ValueError:
            kind = "none or a number" if default is None else type(default).__name__
            raise M2TD3Error(f"--set {name}: expected {kind}, got {text!r}") from None

    def replace(self, **changes: Any) -> Hyperparameters:
        unknown = sorted(set(changes) - set(self.field_names()))
        if unknown:
            raise M2TD3Error(
                f"unknown hyperparameter(s) {', '.join(unknown)}; allowed: "
                + ", ".join(self.field_names())
            )
        return dataclasses.replace(self, **changes)


def transition_layout(spec: EnvSpec) -> dict[str, slice]:
    """Columns of a stored transition (s, a, r, s', h, ω) in one float32 row.

    The replay buffer stores and samples rows of this layout, so a mini-batch reaches the
    compiled update as a single array.
    """
    widths = {
        "obs": spec.obs_dim,
        "action": spec.action_dim,
        "reward": 1,
        "next_obs": spec.obs_dim,
        "terminated": 1,
        "omega": spec.omega_dim,
    }
    layout, start = {}, 0
    for name, width in widths.items():
        layout[name] = slice(start, start + width)
        start += width
    return layout


class Batch(struct.PyTreeNode):
    """A mini-batch of transitions (s, a, r, s', h, ω) (Alg. 2 line 22)."""

    obs: jax.Array
    action: jax.Array
    reward: jax.Array
    next_obs: jax.Array
    terminated: jax.Array
    omega: jax.Array

    @classmethod
    def from_rows(cls, rows: jax.Array, spec: EnvSpec) -> Batch:
        columns = {name: rows[:, cut] for name, cut in transition_layout(spec).items()}
        columns["reward"] = columns["reward"][:, 0]
        columns["terminated"] = columns["terminated"][:, 0]
        return cls(**columns)


class Networks(struct.PyTreeNode):
    """Policy and twin critics (flat float32 vectors, see flat.py) with targets and Adam states."""

    actor: Any
    actor_target: Any
    actor_opt: Any
    critic: Any
    critic_target: Any
    critic_opt: Any


class Candidates(struct.PyTreeNode):
    """The N worst-case candidates ω̂_k = l + (u - l)·sigmoid(logits_k), each with its own Adam."""

    logits: jax.Array  # (N, d)
    opt: Any  # optax state with a leading axis N
    probs: jax.Array  # (N,)
    worst: jax.Array  # int32: k' of the last actor update
    objective: jax.Array  # (N,): mean_i Q1(s_i, μ(s_i), ω̂_k) at the last actor update


class AdversaryPolicy(struct.PyTreeNode):
    """m2td3-adv's adversary ξ_θa(s) (seed Appendix J): a policy (flat vector) with its target and
    Adam state, learned on the protagonist's critic (it has no critic of its own)."""

    actor: jax.Array
    actor_target: jax.Array
    actor_opt: Any  # optax state


class LearnerState(struct.PyTreeNode):
    nets: Networks
    candidates: Candidates | None  # the M2TD3 family's worst-case candidates; None otherwise
    key: jax.Array
    critic_loss: jax.Array
    actor_loss: jax.Array
    #: RARL: the adversary's own learner (critic included); m2td3-adv: its adversary policy.
    adversary: LearnerState | AdversaryPolicy | None = None

    # Typed views for the learners whose state always holds them (checked when traced).
    @property
    def worst_case_candidates(self) -> Candidates:
        """The M2TD3 family's candidates."""
        assert self.candidates is not None, "an M2TD3-family state holds its candidates"
        return self.candidates

    @property
    def adversary_policy(self) -> AdversaryPolicy:
        """m2td3-adv's adversary policy."""
        assert isinstance(self.adversary, AdversaryPolicy), "m2td3-adv's state holds its adversary"
        return self.adversary

    @property
    def adversary_learner(self) -> LearnerState:
        """RARL's adversary learner."""
        assert isinstance(self.adversary, LearnerState), "RARL's state holds its adversary"
        return self.adversary


@dataclass(frozen=True)
class Algorithm:
    """A learner as pure functions over an explicit :class:`LearnerState`.

    - ``init(key) -> state``
    - ``act(state.nets.actor, obs_batch) -> action_batch`` (deterministic μ_θ, jitted)
    - ``actor_params(state)``: the policy's parameters as a Flax pytree (for checkpoints)
    - ``update(state, rows, step, last_episode_length) -> (state, metrics)``: all the learning
      work of one environment step in one compiled call (critic; every ``policy_delay`` steps the
      actor, candidates and targets).
    - ``on_episode_start(state) -> state`` or None: work done at each episode start (the
      official code's refresh); None for the methods that do nothing then.
    - ``actor_template()`` / ``actor_vector(params)``: the policy's parameter pytree (zeros) and
      its flat vector form (e.g. to load a frozen protagonist into ``state.nets.actor``).
    - ``q1(state, obs, action, omega)``: the critic Q_φ1 the actor is trained on.
    - ``omega_hat(state)``: the worst-case candidates ω̂_k in ω units, or None.
    - ``episode_omega(state, rng, step) -> ω or None``: the episode's ω (None: the env's reference).
    """

    name: str
    hp: Hyperparameters
    spec: EnvSpec
    total_steps: int
    critic_uses_omega: bool
    init: Callable[[jax.Array], LearnerState]
    act: Callable[[Any, ArrayLike], jax.Array]  # jitted: a NumPy observation is taken as is
    actor_params: Callable[[LearnerState], Any]
    update: Callable[..., tuple[LearnerState, dict[str, jax.Array]]]
    on_episode_start: Callable[[LearnerState], LearnerState] | None
    actor_template: Callable[[], Any]
    actor_vector: Callable[[Any], jax.Array]
    q1: Callable[[LearnerState, jax.Array, jax.Array, jax.Array], jax.Array]
    omega_hat: Callable[[LearnerState], np.ndarray | None]
    episode_omega: Callable[[LearnerState, np.random.Generator, int], np.ndarray | None]
    #: RARL: ω for the next step, chosen by the adversary from the observation (host side).
    step_omega: (
        Callable[[LearnerState, np.ndarray, np.random.Generator, int], np.ndarray] | None
    ) = None
    #: RARL: the adversary policy's parameters as a Flax pytree (saved with each checkpoint).
    adversary_params: Callable[[LearnerState], Any] | None = None


def omega_std_fraction(hp: Hyperparameters, step: jax.Array | int, total_steps: int) -> jax.Array:
    """Σ_ω / len at ``step``: linear from start to end over decay_fraction × total_steps steps
    counted from step 0 (paper: 0.5 → 0.05 at half of the run) or from T_rand (the official
    SoftM2TD3 lowers Σ_ω in every training call, and training starts at T_rand), then constant."""
    decay_steps = hp.omega_std_decay_fraction * total_steps
    if decay_steps <= 0:
        return jnp.asarray(hp.omega_std_start, jnp.float32)
    origin = hp.start_steps if hp.omega_std_decay_from == "warmup_end" else 0
    elapsed = jnp.asarray(step, jnp.float32) - origin
    progress = jnp.clip(elapsed / decay_steps, 0.0, 1.0)
    return hp.omega_std_start + (hp.omega_std_end - hp.omega_std_start) * progress
