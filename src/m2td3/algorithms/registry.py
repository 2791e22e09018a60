"""Every algorithm by name: ours (:data:`ALGORITHMS`, :data:`ON_POLICY`) and users' own,
registered with :func:`register_algorithm` (docs/algorithms.md, "Your own algorithm").

A user's off-policy learner is a *builder* ``builder(spec, hp, total_steps) -> Algorithm``, as
ours are. :func:`register_algorithm` keeps the builder's import path ``module:qualname`` and the
run's config saves it, so that a process that loads the config records it under the run's
algorithm name (:func:`record_algorithm`, no import): evaluating or reporting a run needs the
policy only, never the user's code. A config never decides what code runs (a run folder may come
from anyone): the learner is built (:func:`make_algorithm`) only from a builder registered in
this process, by the user's own import or on the command line by ``--algorithm MODULE:NAME``,
which imports ``MODULE`` first (:func:`resolve_algorithm`); the config's path must then agree.
"""

from __future__ import annotations

import functools
import importlib
import inspect
import re
from collections.abc import Callable
from dataclasses import dataclass

import jax
import jax.numpy as jnp

from m2td3.algorithms.adversarial import make_m2ddpg_adversarial, make_m2td3_adversarial
from m2td3.algorithms.base import Algorithm, EnvSpec, Hyperparameters
from m2td3.algorithms.m2td3 import make_m2ddpg, make_m2td3, make_soft_m2td3
from m2td3.algorithms.m3ddpg import make_m3ddpg
from m2td3.algorithms.networks import Actor
from m2td3.algorithms.rarl import make_rarl_ddpg, make_rarl_td3, make_td3_attack
from m2td3.algorithms.td3 import make_dr, make_td3
from m2td3.errors import M2TD3Error, did_you_mean

#: What builds an off-policy learner: ``builder(spec, hyperparameters, total_steps)``.
Builder = Callable[[EnvSpec, Hyperparameters, int], Algorithm]

#: Our algorithms: name -> builder.
ALGORITHMS: dict[str, Builder] = {
    "td3": make_td3,
    "dr": make_dr,
    "m2td3": make_m2td3,
    "soft-m2td3": make_soft_m2td3,
    "m2ddpg": make_m2ddpg,
    "m3ddpg": make_m3ddpg,
    "rarl-ddpg": make_rarl_ddpg,
    "rarl-td3": make_rarl_td3,
    "m2td3-adv": make_m2td3_adversarial,
    "m2ddpg-adv": make_m2ddpg_adversarial,
    "td3-attack": make_td3_attack,
}

#: On-policy methods run by training.onpolicy (they are not an ``Algorithm`` record).
ON_POLICY = ("rarl-trpo",)

#: A registered name: what a run folder's name can hold (``<scenario>__<name>__s<seed>``).
NAME = re.compile(r"[A-Za-z0-9](?:[A-Za-z0-9.-]|_(?!_))*")


@dataclass
class Registered:
    """A user's algorithm: its builder's import path, and the builder once imported."""

    target: str  # "module:qualname"
    builder: Builder | None = None


#: Users' algorithms in this process: name -> its builder.
REGISTERED: dict[str, Registered] = {}


def built_in(name: str) -> bool:
    return name in ALGORITHMS or name in ON_POLICY


def algorithm_names() -> list[str]:
    """Every name this process accepts: ours, then the registered ones."""
    return [*ALGORITHMS, *ON_POLICY, *REGISTERED]


def unknown_algorithm(name: str) -> M2TD3Error:
    registered = f"; registered: {', '.join(REGISTERED)}" if REGISTERED else ""
    hint = did_you_mean(name, [*ALGORITHMS, *ON_POLICY, *REGISTERED])
    return M2TD3Error(
        f"unknown algorithm {name!r}; choose one of: {', '.join([*ALGORITHMS, *ON_POLICY])}"
        f"{registered}; or MODULE:NAME for one that MODULE registers with "
        f"m2td3.register_algorithm (docs/algorithms.md){hint}"
    )


def import_target(target: str) -> object:
    """The object at ``module:qualname``; one line when it cannot be imported."""
    module_name, _, qualname = target.partition(":")
    try:
        module = importlib.import_module(module_name)
        return functools.reduce(getattr, qualname.split("."), module)
    except (ImportError, AttributeError) as error:
        raise M2TD3Error(
            f"cannot import {target} ({error}); every process that trains or resumes the run "
            "imports it: install its module or put its folder on PYTHONPATH"
        ) from None


def builder_target(builder: object) -> str:
    """``module:qualname`` of a builder any process can import, or one line saying why not."""
    module = getattr(builder, "__module__", None)
    qualname = getattr(builder, "__qualname__", None)
    shown = getattr(builder, "__name__", None) or type(builder).__name__
    if not callable(builder) or not isinstance(module, str) or not isinstance(qualname, str):
        raise M2TD3Error(
            f"register_algorithm: the builder must be a function defined at the top level of a "
            f"module, got {shown} ({type(builder).__name__})"
        )
    if "<" in qualname or module == "__main__":
        where = "inside a function"
        if module == "__main__":
            where = "in __main__ (a script or notebook)"
        elif qualname.endswith("<lambda>"):
            where = "as a lambda"
        raise M2TD3Error(
            f"register_algorithm: builder {qualname} is defined {where}, so other processes "
            "(resume, background evaluation) cannot import it; define it at the top level of "
            "an importable module"
        )
    target = f"{module}:{qualname}"
    if import_target(target) != builder:
        raise M2TD3Error(
            f"register_algorithm: {target} is not the builder given (it was redefined or "
            "decorated); register the function its module defines at the top level"
        )
    try:
        inspect.signature(builder).bind(None, None, None)
    except (TypeError, ValueError):
        raise M2TD3Error(
            f"register_algorithm: builder {target} must take (spec, hyperparameters, "
            "total_steps) and return an Algorithm"
        ) from None
    return target


def check_name(name: object) -> str:
    if not isinstance(name, str) or not NAME.fullmatch(name):
        raise M2TD3Error(
            f"register_algorithm: the name must be letters, digits, '.', '-' or single '_' "
            f"(it names run folders), got {name!r}"
        )
    ours = {n.lower(): n for n in [*ALGORITHMS, *ON_POLICY]}
    if name.lower() in ours:  # "TD3" would pass for ours in a table, a legend, a folder name
        known = ours[name.lower()]
        same = "is" if name == known else f"differs only in case from {known!r}, and {known!r} is"
        raise M2TD3Error(
            f"register_algorithm: {name!r} {same} one of ours; choose another name (ours: "
            f"{', '.join([*ALGORITHMS, *ON_POLICY])})"
        )
    return name


def register_algorithm(name: str, builder: Builder) -> None:
    """Make ``name`` an algorithm of ``m2td3 train`` / ``m2td3.train``, built by
    ``builder(spec, hyperparameters, total_steps) -> Algorithm`` (an off-policy learner whose
    policy is :class:`~m2td3.algorithms.networks.Actor` with ``hidden`` layers, as ours).

    ``builder`` must be importable by name (defined at the top level of a module, not in
    ``__main__``): the run's config records its ``module:qualname`` so that resuming and
    evaluating in another process find it. Registering the same builder again does nothing;
    another builder under a registered name, or one of our names, is refused."""
    check_name(name)
    target = builder_target(builder)
    record_algorithm(name, target)
    REGISTERED[name].builder = builder


def record_algorithm(name: str, target: str) -> None:
    """A run's config names ``name`` built by ``target``: known in this process from now on
    (never imported from here: only a registration builds it). A different builder already
    under ``name`` is refused."""
    check_name(name)
    known = REGISTERED.get(name)
    if known is None:
        REGISTERED[name] = Registered(target)
    elif known.target != target:
        raise M2TD3Error(
            f"algorithm {name!r} is built by {known.target} in this process, not by {target}; "
            "register each builder under its own name"
        )


def registered_target(name: str) -> str:
    """``module:qualname`` of a registered algorithm's builder (what its config saves)."""
    if name not in REGISTERED:
        raise unknown_algorithm(name)
    return REGISTERED[name].target


def resolve_algorithm(text: str) -> str:
    """The algorithm name ``text`` means: ours or a registered one as it is; ``MODULE:NAME``
    imports ``MODULE``, then ``NAME`` is the name it registered, or its top-level builder
    ``NAME`` (registered under that name)."""
    if built_in(text) or text in REGISTERED:
        return text
    module_name, colon, name = text.partition(":")
    if not colon:
        raise unknown_algorithm(text)
    if not module_name or not name:
        raise M2TD3Error(f"--algorithm MODULE:NAME takes a module and a name, got {text!r}")
    try:
        module = importlib.import_module(module_name)
    except ImportError as error:
        raise M2TD3Error(
            f"--algorithm {text}: cannot import module {module_name!r} ({error}); install it "
            "or put its folder on PYTHONPATH"
        ) from None
    if name in REGISTERED:
        return name
    builder = getattr(module, name, None)
    if builder is None:
        raise M2TD3Error(
            f"--algorithm {text}: module {module_name} neither registers an algorithm {name!r} "
            f"(m2td3.register_algorithm) nor defines a builder {name}"
        )
    register_algorithm(name, builder)
    return name


def make_algorithm(name: str, spec: EnvSpec, hp: Hyperparameters, total_steps: int) -> Algorithm:
    """The learner ``name`` for one run: ours, or one registered in this process, its record
    checked (an ``Algorithm`` whose policy the evaluation can load). A name only recorded from
    a run's config is refused in one line (:func:`unregistered_builder`), never imported."""
    if name in ALGORITHMS:
        return ALGORITHMS[name](spec, hp, total_steps)
    if name not in REGISTERED:
        raise unknown_algorithm(name)
    entry = REGISTERED[name]
    if entry.builder is None:  # only recorded from a run's config: never imported from there
        raise unregistered_builder(name, entry.target)
    algorithm = entry.builder(spec, hp, total_steps)
    check_record(name, entry.target, algorithm, spec, hp)
    return algorithm


def unregistered_builder(name: str, target: str) -> M2TD3Error:
    """A run's config names ``target`` as the builder of ``name``, and nothing in this process
    registered it. A folder's config never decides what code runs (it may come from anyone):
    the builder is imported only where the user names it."""
    module = target.partition(":")[0]
    return M2TD3Error(
        f"algorithm {name!r} is not registered in this process (the run's config.json names "
        f"its builder {target}, but a run folder's config never decides what code runs); name "
        f"it: --algorithm {module}:{name} on the command line, or import {module} (which "
        "registers it) before resuming in Python"
    )


def check_record(
    name: str, target: str, algorithm: object, spec: EnvSpec, hp: Hyperparameters
) -> None:
    """A registered builder's result: an :class:`Algorithm` whose ``actor_template()`` is the
    parameters of our ``Actor`` (what checkpoints are loaded into for evaluation)."""
    if not isinstance(algorithm, Algorithm):
        raise M2TD3Error(
            f"algorithm {name!r}: {target} returned {type(algorithm).__name__}, not an Algorithm"
        )
    actor = Actor(spec.action_dim, float(spec.max_action), tuple(hp.hidden))
    obs = jnp.zeros((1, spec.obs_dim), jnp.float32)
    expected = jax.eval_shape(actor.init, jax.random.PRNGKey(0), obs)
    if parameter_shapes(algorithm.actor_template()) != parameter_shapes(expected):
        raise M2TD3Error(
            f"algorithm {name!r}: the policy parameters of {target} are not those of "
            f"m2td3.algorithms.networks.Actor with hidden={tuple(hp.hidden)}, which evaluation "
            "loads checkpoints into"
        )


def parameter_shapes(params: object) -> list[tuple[str, tuple[int, ...], str]]:
    """Every leaf of a parameter pytree as (path, shape, dtype)."""
    leaves, _ = jax.tree_util.tree_flatten_with_path(params)
    return [
        (jax.tree_util.keystr(path), tuple(leaf.shape), str(jnp.dtype(leaf.dtype)))
        for path, leaf in leaves
    ]


def algorithm_help() -> str:
    """What ``m2td3 train --algorithm`` accepts, for its help: ours, those registered in this
    process when the help is made, and the ``MODULE:NAME`` form."""
    registered = f"; registered: {', '.join(REGISTERED)}" if REGISTERED else ""
    return (
        f"{', '.join([*ALGORITHMS, *ON_POLICY])} (default m2td3){registered}; or MODULE:NAME, "
        "an algorithm MODULE registers with m2td3.register_algorithm (docs/algorithms.md)."
    )
