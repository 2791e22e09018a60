"""A training's settings in a file: ``m2td3 train --config FILE.toml`` reads one, flags given on
the command line override it, and ``m2td3 train --print-config`` writes the resolved settings in
the same format, so a run can be re-created from its own folder (docs/experiments.md).

The file is TOML (read with the standard library's ``tomllib``)::

    scenario = "Hopper-2"   # a name, FILE.json or MODULE:NAME; or a [scenario] table (inline)
    algorithm = "m2td3"
    preset = "paper"
    seed = 0                # or seeds = "0-2" (several seeds in one process)
    steps = 300
    checkpoint_interval = 100

    [hyperparameters]       # any of docs/algorithms.md's, e.g.
    start_steps = 100
    hidden = [32, 32]

    [evaluation]            # the background evaluation while training
    every = 100
    points = 2
    episodes = 1

An unknown key or a value of the wrong type is one line naming the key and its line in the file.
"""

from __future__ import annotations

import dataclasses
import json
import math
import re
import tomllib
from collections.abc import Collection
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from m2td3.algorithms import Hyperparameters
from m2td3.errors import M2TD3Error
from m2td3.run_folder import TrainConfig
from m2td3.scenarios import Scenario, scenario_from_definition, scenario_from_text
from m2td3.scenarios.protocol import LEARNING_CURVE
from m2td3.scenarios.registry import register_scenario

#: Top-level keys and what each holds (what a refusal names).
INTEGER_KEYS = ("seed", "steps", "checkpoint_interval", "state_interval", "log_interval")
STRING_KEYS = ("algorithm", "preset")
TABLE_KEYS = ("hyperparameters", "evaluation")
TOP_KEYS = ("scenario", *STRING_KEYS, *INTEGER_KEYS, "seeds", *TABLE_KEYS)
#: The ``[evaluation]`` table: the background evaluation's settings (``--evaluate-every``,
#: ``--eval-points``, ``--eval-episodes``).
EVALUATION_KEYS = {"every": "evaluate_every", "points": "eval_points", "episodes": "eval_episodes"}


@dataclass(frozen=True)
class TrainSettings:
    """What ``m2td3 train`` runs, as read from a file and the flags: :meth:`config` gives the
    run's :class:`~m2td3.run_folder.TrainConfig`. ``None`` means not given (the default)."""

    scenario: str | Scenario | None = None
    algorithm: str | None = None
    preset: str | None = None
    seed: int | None = None
    seeds: str | None = None
    steps: int | None = None
    checkpoint_interval: int | None = None
    state_interval: int | None = None
    log_interval: int | None = None
    hyperparameters: dict[str, Any] = field(default_factory=dict)
    evaluate_every: int | None = None
    eval_points: int | None = None
    eval_episodes: int | None = None

    def overridden(self, **flags: Any) -> TrainSettings:
        """These settings with every flag given (not None) in place of the file's; ``--set``
        hyperparameters (``hyperparameters=``) go on top of the file's one by one."""
        hyperparameters = {**self.hyperparameters, **(flags.pop("hyperparameters", None) or {})}
        given = {k: v for k, v in flags.items() if v is not None}
        if "seed" in given and self.seeds is not None:  # a flag's one seed beats a file's seeds
            given.setdefault("seeds", None)
        if "seeds" in given and self.seed is not None:
            given.setdefault("seed", None)
        return dataclasses.replace(self, **given, hyperparameters=hyperparameters)

    def config(self) -> TrainConfig:
        if self.scenario is None:
            raise M2TD3Error(
                "--scenario is required (see `m2td3 scenarios`), or give it in --config"
            )
        scenario = (
            scenario_from_text(self.scenario) if isinstance(self.scenario, str) else self.scenario
        )
        given: dict[str, Any] = {
            "algorithm": self.algorithm, "seed": self.seed, "preset": self.preset,
            "steps": self.steps, "checkpoint_interval": self.checkpoint_interval,
            "state_interval": self.state_interval, "log_interval": self.log_interval,
        }  # fmt: skip
        return TrainConfig.create(
            scenario, **{k: v for k, v in given.items() if v is not None},
            overrides=self.hyperparameters,
        )  # fmt: skip

    def background(self) -> dict[str, Any]:
        """The background evaluation's keyword arguments (``evaluate_every`` and its grid)."""
        return {
            "evaluate_every": self.evaluate_every,
            "eval_points": LEARNING_CURVE.points_per_dim if self.eval_points is None
            else self.eval_points,
            "eval_episodes": LEARNING_CURVE.episodes if self.eval_episodes is None
            else self.eval_episodes,
        }


# -- reading ------------------------------------------------------------------------------------
def _line_of(text: str, table: str, key: str) -> int | None:
    """The line of ``key = …`` inside ``[table]`` (``""``: the top level), for an error."""
    current = ""
    for number, line in enumerate(text.splitlines(), 1):
        stripped = line.strip()
        header = re.fullmatch(r"\[\[?\s*([^\]]+?)\s*\]\]?\s*(#.*)?", stripped)
        if header:
            current = header.group(1)
            continue
        if current == table and re.match(rf"[\"']?{re.escape(key)}[\"']?\s*=", stripped):
            return number
    return None


def _where(source: str, text: str, table: str, key: str) -> str:
    line = _line_of(text, table, key)
    name = f"{table}.{key}" if table else key
    return f"{source}{f', line {line}' if line else ''}: {name!r}"


def _is_integer(value: Any) -> bool:
    return isinstance(value, int) and not isinstance(value, bool)


def _hyperparameters(
    raw: Any, source: str, text: str, table: str = "hyperparameters"
) -> dict[str, Any]:
    """The hyperparameters of the table ``table``, each key's type checked (errors name the
    key and its line), then their values by ``Hyperparameters``' own checks."""
    if not isinstance(raw, dict):
        raise M2TD3Error(f"{_where(source, text, '', 'hyperparameters')} must be a table")
    defaults = {f.name: f.default for f in dataclasses.fields(Hyperparameters)}
    values: dict[str, Any] = {}
    for key, value in raw.items():
        where = _where(source, text, table, key)
        if key not in defaults:
            raise M2TD3Error(f"{where} is not a hyperparameter; allowed: {', '.join(defaults)}")
        default = defaults[key]
        if isinstance(default, bool):
            ok = isinstance(value, bool)
        elif isinstance(default, int):
            ok = _is_integer(value)
        elif isinstance(default, tuple):
            ok = isinstance(value, list) and all(_is_integer(v) for v in value)
            value = tuple(value) if ok else value
        elif default is None or isinstance(default, float):
            if default is None and value == "none":
                value, ok = None, True
            else:
                ok = isinstance(value, int | float) and not isinstance(value, bool)
                value = float(value) if ok else value  # 1 means 1.0, as --set reads it
        else:
            ok = isinstance(value, str)
        if not ok:
            kind = type(default).__name__ if default is not None else "float"
            shown = {"tuple": "list of integers", "float": "number", "str": "string"}.get(
                kind, kind
            )
            extra = ' (or "none")' if default is None else ""
            raise M2TD3Error(f"{where} must be a {shown}{extra}, got {value!r}")
        values[key] = value
    try:
        Hyperparameters().replace(**values)  # the values' own checks (ranges, choices)
    except M2TD3Error as error:
        raise M2TD3Error(f"{source}: {error}") from None
    return values


def _load_toml(text: str, source: str) -> dict[str, Any]:
    """A TOML text's table, or one line naming the file (train's and sweep's settings alike)."""
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as error:
        raise M2TD3Error(f"{source}: not TOML ({error})") from None


def parse_settings(text: str, source: str = "settings") -> TrainSettings:
    """The settings of a TOML text; every key and type checked, one line each."""
    data = _load_toml(text, source)
    values: dict[str, Any] = {}
    for key, value in data.items():
        where = _where(source, text, "", key)
        if key not in TOP_KEYS:
            raise M2TD3Error(f"{where} is not a setting; allowed: {', '.join(TOP_KEYS)}")
        if key in INTEGER_KEYS and not _is_integer(value):
            raise M2TD3Error(f"{where} must be an integer, got {value!r}")
        if key in STRING_KEYS and not isinstance(value, str):
            raise M2TD3Error(f"{where} must be a string, got {value!r}")
        if key == "seeds":
            if isinstance(value, list) and value and all(_is_integer(s) for s in value):
                value = ",".join(str(s) for s in value)
            elif not isinstance(value, str):
                raise M2TD3Error(
                    f'{where} must be a list of integers or text such as "0-9", got {value!r}'
                )
        if key == "scenario":
            if isinstance(value, dict):
                header = f"{source}, [scenario]"
                value = scenario_from_definition(value, header)
                register_scenario(value)
            elif not isinstance(value, str):
                raise M2TD3Error(
                    f"{where} must be a scenario's name, FILE.json, MODULE:NAME or a [scenario] "
                    f"table, got {value!r}"
                )
        if key == "hyperparameters":
            value = _hyperparameters(value, source, text)
        if key == "evaluation":
            if not isinstance(value, dict):
                raise M2TD3Error(f"{where} must be a table")
            for name, setting in value.items():
                inner = _where(source, text, "evaluation", name)
                if name not in EVALUATION_KEYS:
                    raise M2TD3Error(
                        f"{inner} is not an evaluation setting; allowed: "
                        f"{', '.join(EVALUATION_KEYS)}"
                    )
                if not _is_integer(setting):
                    raise M2TD3Error(f"{inner} must be an integer, got {setting!r}")
                values[EVALUATION_KEYS[name]] = setting
            continue
        values[key] = value
    if "seed" in values and "seeds" in values:
        raise M2TD3Error(f"{source}: give seed or seeds, not both")
    return TrainSettings(**values)


def read_settings(path: str | Path) -> TrainSettings:
    """The settings of the TOML file ``path`` (``m2td3 train --config``)."""
    file = Path(path)
    try:
        text = file.read_text(encoding="utf-8")
    except OSError as error:
        raise M2TD3Error(f"--config {file}: cannot be read ({error.strerror or error})") from None
    except UnicodeDecodeError:
        raise M2TD3Error(f"--config {file}: not a UTF-8 text file") from None
    return parse_settings(text, str(file))


# -- writing ------------------------------------------------------------------------------------
def _toml_value(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        if math.isnan(value):
            return "nan"
        if math.isinf(value):
            return "inf" if value > 0 else "-inf"
        text = repr(value)  # round-trips every float64
        return text if any(c in text for c in ".en") else f"{text}.0"
    if isinstance(value, str):
        return json.dumps(value, ensure_ascii=False)  # a TOML basic string
    if isinstance(value, list | tuple):
        return "[" + ", ".join(_toml_value(v) for v in value) + "]"
    raise M2TD3Error(f"cannot write {value!r} as a TOML value")


def _toml_inline(value: dict[str, Any]) -> str:
    return "{ " + ", ".join(f"{json.dumps(k)} = {_toml_value(v)}" for k, v in value.items()) + " }"


def settings_toml(
    config: TrainConfig, evaluation: dict[str, Any] | None = None, seeds: str | None = None
) -> str:
    """The TOML that :func:`parse_settings` reads back into ``config`` (every hyperparameter
    written, so a later change of a preset's defaults cannot change the run), with the
    background ``evaluation`` settings when given (``evaluate_every`` and its grid)."""
    module = config.algorithm_builder.partition(":")[0]
    algorithm = f"{module}:{config.algorithm}" if module else config.algorithm
    lines = ["# m2td3 train --config FILE (docs/experiments.md)"]
    if not config.scenario_definition:
        lines.append(f"scenario = {_toml_value(config.scenario)}")
    lines += [f"algorithm = {_toml_value(algorithm)}", f"preset = {_toml_value(config.preset)}"]
    lines.append(f"seeds = {_toml_value(seeds)}" if seeds else f"seed = {config.seed}")
    for key in ("steps", "checkpoint_interval", "state_interval", "log_interval"):
        lines.append(f"{key} = {getattr(config, key)}")
    if config.protagonist:
        raise M2TD3Error("a td3-attack run (an attack of a saved policy) has no settings file")
    lines += ["", "[hyperparameters]"]
    for f in dataclasses.fields(config.hyperparameters):
        value = getattr(config.hyperparameters, f.name)
        lines.append(f"{f.name} = {_toml_value('none' if value is None else value)}")
    if evaluation and evaluation.get("evaluate_every") is not None:
        lines += ["", "[evaluation]"]
        for name, key in EVALUATION_KEYS.items():
            lines.append(f"{name} = {evaluation[key]}")
    if config.scenario_definition:
        definition = config.scenario_definition
        lines += ["", "[scenario]"]
        for key, value in definition.items():
            if key == "parameters" or value is None:
                continue
            if key == "base_kwargs":
                lines.append(f"base_kwargs = {_toml_inline(value)}")
            else:
                lines.append(f"{key} = {_toml_value(value)}")
        for parameter in definition["parameters"]:
            lines += ["", "[[scenario.parameters]]"]
            lines += [f"{k} = {_toml_value(v)}" for k, v in parameter.items()]
    return "\n".join(lines) + "\n"


# -- a sweep's plan -----------------------------------------------------------------------------
#: ``m2td3 sweep --config``'s keys: the plan, and hyperparameters for every job, one algorithm's
#: jobs (``[hyperparameters.m2td3]``) or one (algorithm, scenario)'s
#: (``[hyperparameters.m2td3."Hopper-2"]``), as rl-zoo's per-(algorithm, env) files do.
SWEEP_KEYS = ("algorithms", "scenarios", "seeds", "scale", "episodes", "evaluate_every",
              "hyperparameters")  # fmt: skip


@dataclass(frozen=True)
class JobHyperparameters:
    """A sweep's hyperparameters: for every job, then an algorithm's, then an (algorithm,
    scenario)'s, each on top of the one before."""

    every: dict[str, Any] = field(default_factory=dict)
    by_algorithm: dict[str, dict[str, Any]] = field(default_factory=dict)
    by_pair: dict[tuple[str, str], dict[str, Any]] = field(default_factory=dict)

    def for_job(self, algorithm: str, scenario: str) -> dict[str, Any]:
        return {
            **self.every,
            **self.by_algorithm.get(algorithm, {}),
            **self.by_pair.get((algorithm, scenario), {}),
        }

    def check_names(self, algorithms: list[str], scenarios: list[str], source: str) -> None:
        """A table naming no algorithm or (algorithm, scenario) of the sweep is a typo."""
        for algorithm in self.by_algorithm:
            if algorithm not in algorithms:
                raise M2TD3Error(
                    f"{source}: [hyperparameters.{algorithm}] names no algorithm of the sweep "
                    f"({', '.join(algorithms)})"
                )
        for algorithm, scenario in self.by_pair:
            if algorithm not in algorithms or scenario not in scenarios:
                raise M2TD3Error(
                    f'{source}: [hyperparameters.{algorithm}."{scenario}"] names no (algorithm, '
                    f"scenario) of the sweep ({', '.join(algorithms)} × {', '.join(scenarios)})"
                )


def override_text(value: Any) -> str:
    """A hyperparameter as a job's ``--set name=TEXT`` (``Hyperparameters.parse`` reads it)."""
    if value is None:
        return "none"
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, tuple | list):
        return ",".join(str(v) for v in value)
    return repr(value) if isinstance(value, float) else str(value)


@dataclass(frozen=True)
class SweepSettings:
    """What ``m2td3 sweep --config FILE`` reads (None: not in the file)."""

    algorithms: list[str] | None = None
    scenarios: list[str] | None = None
    seeds: str | None = None
    scale: float | None = None
    episodes: int | None = None
    evaluate_every: int | None = None
    hyperparameters: JobHyperparameters = field(default_factory=JobHyperparameters)


def _names(value: Any, where: str) -> list[str]:
    if not isinstance(value, list) or not value or not all(isinstance(v, str) for v in value):
        raise M2TD3Error(f"{where} must be a non-empty list of strings, got {value!r}")
    return list(value)


def parse_sweep_settings(text: str, source: str = "settings") -> SweepSettings:
    """The sweep plan of a TOML text; every key and type checked, one line each."""
    data = _load_toml(text, source)
    values: dict[str, Any] = {}
    for key, value in data.items():
        where = _where(source, text, "", key)
        if key not in SWEEP_KEYS:
            raise M2TD3Error(f"{where} is not a sweep setting; allowed: {', '.join(SWEEP_KEYS)}")
        if key in ("algorithms", "scenarios"):
            value = _names(value, where)
        elif key == "seeds":
            if isinstance(value, list) and value and all(_is_integer(s) for s in value):
                value = ",".join(str(s) for s in value)
            elif not isinstance(value, str):
                raise M2TD3Error(f'{where} must be a list of integers or text such as "0-9"')
        elif key == "scale":
            if isinstance(value, bool) or not isinstance(value, int | float):
                raise M2TD3Error(f"{where} must be a number, got {value!r}")
            value = float(value)
        elif key in ("episodes", "evaluate_every"):
            if not _is_integer(value):
                raise M2TD3Error(f"{where} must be an integer, got {value!r}")
        elif key == "hyperparameters":
            value = _job_hyperparameters(value, source, text)
        values[key] = value
    return SweepSettings(**values)


def _job_hyperparameters(raw: Any, source: str, text: str) -> JobHyperparameters:
    if not isinstance(raw, dict):
        raise M2TD3Error(f"{_where(source, text, '', 'hyperparameters')} must be a table")
    every = {k: v for k, v in raw.items() if not isinstance(v, dict)}
    by_algorithm, by_pair = {}, {}
    for algorithm, table in raw.items():
        if not isinstance(table, dict):
            continue
        own = {k: v for k, v in table.items() if not isinstance(v, dict)}
        by_algorithm[algorithm] = _hyperparameters(
            own, source, text, f"hyperparameters.{algorithm}"
        )
        for scenario, inner in table.items():
            if isinstance(inner, dict):
                header = f'hyperparameters.{algorithm}."{scenario}"'
                by_pair[(algorithm, scenario)] = _hyperparameters(inner, source, text, header)
    return JobHyperparameters(_hyperparameters(every, source, text), by_algorithm, by_pair)


def sweep_plan_options(
    flags: dict[str, Any], config_file: str | Path | None, given: Collection[str] = ()
) -> dict[str, Any]:
    """``m2td3 sweep``'s plan options: ``flags``' values, with ``config_file``'s plan under the
    flags ``given`` on the command line (a flag given beats the file; the file beats a flag's
    default), and the file's hyperparameters for the jobs."""
    if config_file is None:
        return flags
    file = read_sweep_settings(config_file)
    chosen = {name: value if name in given or getattr(file, name) is None else getattr(file, name)
              for name, value in flags.items()}  # fmt: skip
    return {**chosen, "hyperparameters": file.hyperparameters, "source": str(config_file)}


def read_sweep_settings(path: str | Path) -> SweepSettings:
    """The sweep plan of the TOML file ``path`` (``m2td3 sweep --config``)."""
    file = Path(path)
    try:
        text = file.read_text(encoding="utf-8")
    except OSError as error:
        raise M2TD3Error(f"--config {file}: cannot be read ({error.strerror or error})") from None
    except UnicodeDecodeError:
        raise M2TD3Error(f"--config {file}: not a UTF-8 text file") from None
    return parse_sweep_settings(text, str(file))
