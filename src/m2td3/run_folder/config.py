"""The run configuration: everything needed to rerun a training, saved as ``config.json``."""

from __future__ import annotations

import dataclasses
import itertools
import math
import numbers
import re
from dataclasses import dataclass, field
from typing import Any

from m2td3.algorithms import ON_POLICY, Hyperparameters, preset_hyperparameters
from m2td3.algorithms.registry import (
    built_in,
    record_algorithm,
    registered_target,
    resolve_algorithm,
    unknown_algorithm,
)
from m2td3.errors import M2TD3Error
from m2td3.scenarios import ForceScenario, Scenario, get_scenario
from m2td3.scenarios.registry import (
    is_user_scenario,
    record_scenario,
    scenario_definition,
    use_scenario,
)

CONFIG_VERSION = 1
#: The largest seed NumPy and JAX seeding both take (a uint32), and the largest integer
#: setting a compiled update can hold (an int32).
MAX_SEED = 2**32 - 1
MAX_INT = 2**31 - 1
GIB = 2**30
#: The integer fields of a config and the range each allows (what a refusal names).
INTEGER_FIELDS = {
    "seed": (0, MAX_SEED),
    "steps": (1, MAX_INT),
    "checkpoint_interval": (1, MAX_INT),
    "state_interval": (1, MAX_INT),
    "log_interval": (1, MAX_INT),
}


def _not_an_integer(name: str, value: Any) -> M2TD3Error:
    low, high = INTEGER_FIELDS[name]
    return M2TD3Error(
        f"{name} must be an integer from {low} to {high}, got {value!r} ({type(value).__name__})"
    )


def _integer(name: str, value: Any) -> int:
    """``value`` as a plain int, or one line naming the field: a float (1500.7, 0.9, NaN, inf)
    or a bool is refused, never truncated (``int(1500.7)`` would silently train 1500 steps).
    NumPy integers are taken (``seed=np.int64(3)`` from an array of seeds)."""
    if isinstance(value, numbers.Integral) and not isinstance(value, bool):
        return int(value)
    raise _not_an_integer(name, value)


@dataclass(frozen=True)
class TrainConfig:
    """A training run. ``steps`` and ``checkpoint_interval`` default to the scenario's budget."""

    scenario: str
    algorithm: str = "m2td3"
    seed: int = 0
    preset: str = "paper"
    steps: int = 0
    checkpoint_interval: int = 0
    #: Full training state (buffer, optimisers, RNGs) is saved at the first episode end after
    #: every ``state_interval`` steps; resume loses at most that much work.
    state_interval: int = 0
    log_interval: int = 1000
    hyperparameters: Hyperparameters = field(default_factory=Hyperparameters)
    #: td3-attack: the attacked policy checkpoint, ``RUN_DIR@STEP`` (its parameters are frozen).
    protagonist: str = ""
    #: A registered algorithm (``m2td3.register_algorithm``): its builder's ``module:qualname``,
    #: which a process that builds the learner must have registered (never imported from the
    #: config); empty for ours (and then not saved).
    algorithm_builder: str = ""
    #: A user scenario's whole definition (``m2td3.scenarios.scenario_definition``): a later
    #: process rebuilds the scenario from it, never from the user's code; empty for ours (and
    #: then not saved).
    scenario_definition: dict[str, Any] = field(default_factory=dict, hash=False)

    @classmethod
    def create(
        cls,
        scenario: str | Scenario | ForceScenario,
        algorithm: str = "m2td3",
        seed: int = 0,
        preset: str = "paper",
        steps: int | None = None,
        checkpoint_interval: int | None = None,
        state_interval: int | None = None,
        log_interval: int = 1000,
        overrides: dict[str, Any] | None = None,
        protagonist: str = "",
    ) -> TrainConfig:
        """Resolve defaults: the preset's hyperparameters with ``overrides`` on top, and the
        scenario's budget and checkpoint interval. ``algorithm`` is one of ours, a registered
        one, or ``MODULE:NAME`` (``MODULE`` imported first: it registers ``NAME``).
        ``scenario`` is a name (ours, or one registered in this process) or a scenario value;
        a user scenario's definition is recorded in the config."""
        info = use_scenario(scenario)
        algorithm = resolve_algorithm(algorithm)
        builder = "" if built_in(algorithm) else registered_target(algorithm)
        overrides = dict(overrides or {})
        if isinstance(info, ForceScenario) and algorithm in ("dr", "m3ddpg"):
            # Forces are drawn at every step while acting (DR: "random forces").
            overrides.setdefault("omega_per_step", True)
        hp = preset_hyperparameters(preset, algorithm).replace(**overrides)
        # Checked before any arithmetic: min(1500.7, …) or int(nan) would truncate or raise.
        steps = info.budget_steps if steps is None else _integer("steps", steps)
        interval = (
            info.checkpoint_interval
            if checkpoint_interval is None
            else _integer("checkpoint_interval", checkpoint_interval)
        )
        interval = min(interval, steps)
        config = cls(
            scenario=info.name,
            algorithm=algorithm,
            seed=_integer("seed", seed),
            preset=preset,
            steps=steps,
            checkpoint_interval=interval,
            state_interval=(
                interval if state_interval is None else _integer("state_interval", state_interval)
            ),
            log_interval=_integer("log_interval", log_interval),
            hyperparameters=hp,
            protagonist=protagonist,
            algorithm_builder=builder,
            scenario_definition=scenario_definition(info) if is_user_scenario(info) else {},
        )
        config.validate()
        return config

    def validate(self) -> None:
        for name in INTEGER_FIELDS:  # a config built directly, not through create()
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int):
                raise _not_an_integer(name, value)
        for name in ("steps", "checkpoint_interval", "state_interval", "log_interval"):
            if getattr(self, name) < 1:
                raise M2TD3Error(f"{name} must be >= 1, got {getattr(self, name)}")
        for name in ("steps", "checkpoint_interval", "state_interval", "log_interval"):
            if getattr(self, name) > MAX_INT:
                raise M2TD3Error(f"{name} must be <= {MAX_INT:,}, got {getattr(self, name):,}")
        if self.seed < 0:
            raise M2TD3Error(f"seed must be >= 0, got {self.seed}")
        if self.seed > MAX_SEED:
            raise M2TD3Error(
                f"seed must be <= {MAX_SEED} (what NumPy and JAX seeding take), got {self.seed}"
            )
        for f in dataclasses.fields(self.hyperparameters):
            value = getattr(self.hyperparameters, f.name)
            values = value if isinstance(value, tuple) else (value,)
            if any(isinstance(v, int) and not isinstance(v, bool) and v > MAX_INT for v in values):
                raise M2TD3Error(
                    f"hyperparameter {f.name}={value} is too large: at most {MAX_INT:,} "
                    "(an int32 of the compiled update)"
                )
        self.check_scenario()
        self.check_algorithm()
        hp = self.hyperparameters
        if self.algorithm not in ON_POLICY:
            if hp.batch_size > self.steps:
                raise M2TD3Error(
                    f"hyperparameter batch_size={hp.batch_size} exceeds the run's {self.steps} "
                    "steps: no update would ever run; lower batch_size or raise --steps"
                )
            if not hp.learn_during_warmup and self.steps - hp.start_steps < 1:
                raise M2TD3Error(
                    f"start_steps={hp.start_steps} leaves none of the {self.steps} steps to "
                    "learn from (this preset learns only after the warm-up); lower start_steps"
                )

    def check_scenario(self, source: str = "config.json") -> None:
        """Ours by name; a user scenario by its recorded definition, which this process then
        knows under the run's name (refused when that name means another scenario here)."""
        if not self.scenario_definition:
            if is_user_scenario(get_scenario(self.scenario)):
                raise M2TD3Error(
                    f"{source}: scenario {self.scenario!r} is a user scenario, and the config "
                    "lacks its scenario_definition (TrainConfig.create records it)"
                )
            return
        recorded = record_scenario(self.scenario_definition, f"run config {source}")
        if recorded.name != self.scenario:
            raise M2TD3Error(
                f"run config {source}: scenario {self.scenario!r} but scenario_definition "
                f"describes {recorded.name!r}"
            )

    def check_algorithm(self) -> None:
        """Ours without a builder; any other with its builder's ``module:qualname``, recorded in
        this process under the run's name and never imported from here: the config never
        decides what code runs (the learner is built only from a builder the user registered)."""
        if built_in(self.algorithm):
            if self.algorithm_builder:
                raise M2TD3Error(
                    f"algorithm {self.algorithm} is one of ours; algorithm_builder must be empty, "
                    f"got {self.algorithm_builder!r}"
                )
            return
        if not self.algorithm_builder:
            raise unknown_algorithm(self.algorithm)
        module, colon, qualname = self.algorithm_builder.partition(":")
        if not (module and colon and qualname):
            raise M2TD3Error(
                f"algorithm_builder must be module:qualname, got {self.algorithm_builder!r}"
            )
        record_algorithm(self.algorithm, self.algorithm_builder)

    def memory_estimate(self, spec: Any, seeds: int = 1) -> dict[str, int]:
        """Bytes the run will allocate, estimated before anything is: the replay buffer
        (``min(buffer_size, steps)`` float32 rows) and the networks (parameters, targets, two
        Adam moments, a gradient and an update's temporaries: 6 copies of every parameter), for
        ``seeds`` runs trained together."""
        hp = self.hyperparameters
        row = 2 * spec.obs_dim + spec.action_dim + spec.omega_dim + 2
        rows = 0 if self.algorithm in ON_POLICY else min(hp.buffer_size, self.steps)

        def mlp(sizes: list[int]) -> int:
            return sum(a * b + b for a, b in itertools.pairwise(sizes))

        hidden = list(hp.hidden)
        actor = mlp([spec.obs_dim, *hidden, spec.action_dim])
        critic = mlp([spec.obs_dim + spec.action_dim + spec.omega_dim, *hidden, 1])
        parameters = actor * 2 + critic * max(hp.n_critics, 1)  # RARL: an adversary actor
        parameters += hp.n_candidates * (spec.omega_dim + 2)  # M2TD3's ω̂_k, p_k, objectives
        activations = hp.batch_size * sum(hidden) * 3 * 4  # forward and backward, 3 networks
        return {
            "buffer": rows * row * 4 * seeds,
            "buffer_rows": rows,
            "row_floats": row,
            "networks": (parameters * 6 * 4 + activations) * seeds,
        }

    def check_memory(self, spec: Any, seeds: int = 1, available: int | None = None) -> None:
        """One line, before any folder is made, when the run cannot fit in memory."""
        need = self.memory_estimate(spec, seeds)
        total = need["buffer"] + need["networks"]
        have = machine_memory() if available is None else available
        if have and total > have:
            hp = self.hyperparameters
            parts = []
            if need["buffer"]:
                parts.append(
                    f"replay buffer {need['buffer'] / GIB:,.1f} GiB: {need['buffer_rows']:,} "
                    f"rows × {need['row_floats']} float32"
                )
            hidden = ",".join(map(str, hp.hidden))
            parts.append(f"networks {need['networks'] / GIB:,.1f} GiB: hidden={hidden}")
            raise M2TD3Error(
                f"this run needs about {total / GIB:,.1f} GiB of memory ({'; '.join(parts)}"
                f"{f', for {seeds} seeds' if seeds > 1 else ''}) and this machine has "
                f"{have / GIB:,.1f} GiB; lower buffer_size or hidden"
            )

    def to_json(self) -> dict[str, Any]:
        data = dataclasses.asdict(self)
        data["hyperparameters"]["hidden"] = list(self.hyperparameters.hidden)
        if not self.algorithm_builder:  # ours: config.json as before registered algorithms
            del data["algorithm_builder"]
        if not self.scenario_definition:  # ours: config.json as before user scenarios
            del data["scenario_definition"]
        return {"version": CONFIG_VERSION, **data}

    @classmethod
    def from_json(cls, data: Any, source: str = "config.json") -> TrainConfig:
        """The config saved by :meth:`to_json`; any missing key or wrong type is one error line
        naming ``source``."""
        if not isinstance(data, dict):
            raise M2TD3Error(f"corrupt run config {source}: expected a JSON object")
        data = dict(data)
        version = data.pop("version", None)
        if version != CONFIG_VERSION:
            raise M2TD3Error(
                f"run config {source}: version {version!r} is not supported "
                f"(expected {CONFIG_VERSION})"
            )
        data.setdefault("algorithm_builder", "")  # saved for registered algorithms only
        data.setdefault("scenario_definition", {})  # saved for user scenarios only
        if not isinstance(data["scenario_definition"], dict):
            raise M2TD3Error(f"corrupt run config {source}: scenario_definition must be an object")
        expected = {f.name: f for f in dataclasses.fields(cls)}
        if set(data) != set(expected):
            missing = sorted(set(expected) - set(data))
            extra = sorted(set(data) - set(expected))
            detail = "; ".join(
                part
                for part in (
                    f"missing {', '.join(missing)}" if missing else "",
                    f"unknown {', '.join(extra)}" if extra else "",
                )
                if part
            )
            raise M2TD3Error(f"corrupt run config {source}: {detail}")
        for name in ("steps", "checkpoint_interval", "state_interval", "log_interval", "seed"):
            if not isinstance(data[name], int) or isinstance(data[name], bool):
                raise M2TD3Error(f"corrupt run config {source}: {name} must be an integer")
        for name in ("scenario", "algorithm", "preset", "protagonist", "algorithm_builder"):
            if not isinstance(data[name], str):
                raise M2TD3Error(f"corrupt run config {source}: {name} must be a string")
        hp = data.pop("hyperparameters")
        if not isinstance(hp, dict):
            raise M2TD3Error(f"corrupt run config {source}: hyperparameters must be an object")
        hp = dict(hp)
        try:
            hp["hidden"] = tuple(hp["hidden"])
            config = cls(**data, hyperparameters=Hyperparameters.from_json(hp))
        except (KeyError, TypeError, ValueError) as error:
            raise M2TD3Error(f"corrupt run config {source}: {error}") from None
        except M2TD3Error as error:
            raise M2TD3Error(f"run config {source}: {error}") from None
        config.check_scenario(source)  # its recorded definition, errors naming the file
        config.validate()
        return config

    def command_line(self, run_dir: str = "NEW_FOLDER") -> str:
        """The ``m2td3 train`` command that starts a new run with this configuration."""
        default = TrainConfig.create(self.scenario, self.algorithm, preset=self.preset)
        # A registered algorithm as MODULE:NAME: its builder's module registers it (the docs').
        module = self.algorithm_builder.partition(":")[0]
        algorithm = f"{module}:{self.algorithm}" if module else self.algorithm
        parts = ["m2td3 train", f"--scenario {self.scenario}", f"--algorithm {algorithm}"]
        parts += [f"--seed {self.seed}", f"--steps {self.steps}"]
        if self.preset != "paper":
            parts.append(f"--preset {self.preset}")
        parts += [
            f"--checkpoint-interval {self.checkpoint_interval}",
            f"--state-interval {self.state_interval}",
            f"--log-interval {self.log_interval}",
        ]
        for name in default.differences(self):
            if name.startswith("hyperparameters."):
                key = name.removeprefix("hyperparameters.")
                value = getattr(self.hyperparameters, key)
                text = ",".join(map(str, value)) if isinstance(value, tuple) else str(value)
                parts.append(f"--set {key}={text}")
        return " ".join([*parts, f"--run-dir {run_dir}"])

    def differences(self, other: TrainConfig) -> list[str]:
        """Names of the fields (``hyperparameters.x`` for nested ones) that differ."""
        mine, theirs = self.to_json(), other.to_json()
        keys = [*mine, *(k for k in theirs if k not in mine)]  # algorithm_builder: one side only
        names = [
            k for k in keys if k != "hyperparameters" and not _same(mine.get(k), theirs.get(k))
        ]
        names += [
            f"hyperparameters.{k}"
            for k in mine["hyperparameters"]
            if not _same(mine["hyperparameters"][k], theirs["hyperparameters"][k])
        ]
        return names


#: Seeds one command may name (a range of billions would only exhaust the memory).
MAX_SEEDS = 10_000


def parse_seeds(text: str, argument: str = "--seeds") -> list[int]:
    """``"0-9"``, ``"0,3,5"`` or a mix: ``"0-2,7"``; ranges ascending, seeds >= 0, no repeats.
    ``argument`` is what the user typed it as (``--seeds`` on the command line, ``seeds`` in
    Python), so a refusal names the user's own argument."""
    seeds: list[int] = []
    shown = f"{argument} {text!r}" if argument.startswith("--") else f"{argument}={text!r}"
    usage = (
        f"{argument} takes the form 0-9, 0,3,5 or 0-2,7 (seeds >= 0, ranges low-high); got {text!r}"
    )
    for part in text.split(","):
        match = re.fullmatch(r"\s*(\d+)\s*(?:-\s*(\d+)\s*)?", part)
        if not match:
            raise M2TD3Error(usage)
        low, high = int(match.group(1)), int(match.group(2) or match.group(1))
        if high < low:
            raise M2TD3Error(usage)
        if high > MAX_SEED or high - low >= MAX_SEEDS:
            raise M2TD3Error(
                f"{shown}: seeds must be <= {MAX_SEED} (what NumPy and JAX seeding "
                f"take), at most {MAX_SEEDS:,} of them"
            )
        seeds += range(low, high + 1)
    if len(set(seeds)) != len(seeds):
        raise M2TD3Error(f"{shown} names a seed twice")
    return seeds


def _same(a: Any, b: Any) -> bool:
    """Equality that treats NaN as equal to itself (a saved NaN must match its own config)."""
    if isinstance(a, float) and isinstance(b, float) and math.isnan(a) and math.isnan(b):
        return True
    return a == b


def machine_memory() -> int:
    """Bytes of memory this process can use: the host's physical memory, or an accelerator's
    when JAX runs on one (0: unknown)."""
    import os

    try:
        host = os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")
    except (ValueError, OSError, AttributeError):
        host = 0
    try:
        import jax

        if jax.default_backend() != "cpu":
            stats = jax.devices()[0].memory_stats() or {}
            limit = int(stats.get("bytes_limit", 0))
            return min(host, limit) if host and limit else limit or host
    except Exception:  # no accelerator information: the host's memory decides
        pass
    return host


def parse_count(flag: str, text: str) -> int:
    """A count as a person types it: ``20000``, ``20_000`` or ``2e4`` (a whole number), else
    one line naming ``flag``."""
    cleaned = text.strip().replace("_", "")
    try:
        value: float | int | None = (
            float(cleaned) if any(c in cleaned for c in ".eE") else int(cleaned)
        )
    except ValueError:
        value = None
    if value is None or (isinstance(value, float) and not value.is_integer()):
        raise M2TD3Error(f"{flag} takes a whole number (20000, 20_000 or 2e4), got {text!r}")
    return int(value)
