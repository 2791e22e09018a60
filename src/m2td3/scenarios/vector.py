"""One ω per sub-environment: the scenarios' own vector environment.

:class:`OmegaVectorEnv` is a ``gymnasium.vector.VectorEnv`` over ``num_envs`` copies of one
scenario (model-constant or force), each with its own ω. It is every id's
``vector_entry_point``, so ``gymnasium.make_vec("m2td3/Hopper-2-v0", 8)`` returns it, and every
rollout of the project (training, evaluation grids, attacks, render) steps environments through
it.

- ``reset(seed=int | [int, ...] | None, options={"omega": W, "model_omega": mask,
  "reset_mask": mask})``: ``W`` of shape ``(num_envs, d)`` (one row per sub-env) or ``(d,)``
  (every sub-env); ``model_omega[i]``: sub-env ``i`` back to the model file's own value (the
  reference, which may lie outside Ω; its row of ``W``, if any, is not used); ``reset_mask``:
  only those sub-envs are reset (the others keep their state and ω). An int seed gives sub-env
  ``i`` the seed ``seed + i`` (Gymnasium's rule); seeds are non-negative ints (or None), as
  Gymnasium's seeding takes. ω is checked by the single env's rules
  (``UncertaintySet.validate_rows``). Unknown option keys are refused.
- ``step(actions)`` returns ``obs, rewards, terminated, truncated, infos`` with
  ``infos["omega"]`` (``num_envs, d``): the ω of that step. Truncation is the time limit
  (``max_episode_steps``, the registered 1,000 by default).
- ``set_omega(W, mask=None)``: ω for the next step on (RARL's per-step ω; on force envs, the
  push of the next step only, as :meth:`ForceEnv.set_force`).
- **Autoreset: disabled** (``metadata["autoreset_mode"] = AutoresetMode.DISABLED``). A sub-env
  whose episode ended is *not stepped* until it is reset (``reset_mask``): its row keeps the
  final observation, with reward 0 and both flags false; ``infos["stepped"]`` says which rows
  stepped. The project's rollouts run fixed episodes and reset exactly the sub-envs that
  finished, which this makes cheap and explicit. A sub-env never reset is treated the same way,
  but ``step`` (or ``render``) before the first reset raises ``ResetNeeded``, as a
  ``gymnasium.make`` env does.

Backends (``backend=``, passed through ``gymnasium.make_vec(id, n, backend=...)``): ``native``
(the default wherever it covers the base env), ``gymnasium`` (the reference semantics) and the
optional, approximate ``mjx``; :mod:`m2td3.scenarios.backends` is their registry and says what
each promises.

``workers=W`` splits the sub-envs into ``W`` contiguous slices, each stepped by a worker process
of its own (``m2td3.scenarios.worker``, started by :func:`m2td3.children.start`: one thread, no
working folder on its ``sys.path``, dead as soon as its parent is; ``.npy`` records over pipes:
nothing is pickled, a user scenario travels as JSON, and a user's script needs no ``__main__``
guard).
Results never depend on the number of workers, nor on the backend among the exact ones
(native, gymnasium).
"""

from __future__ import annotations

import dataclasses
import io
import json
import signal
import subprocess
import sys
from collections.abc import Mapping, Sequence
from typing import Any, cast

import gymnasium as gym
import numpy as np
from gymnasium.error import ResetNeeded
from gymnasium.spaces import Box
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

import m2td3.children as children
from m2td3.errors import M2TD3Error
from m2td3.scenarios.backends import Dynamics, choose_backend, get_backend
from m2td3.scenarios.catalog import MAX_EPISODE_STEPS, Scenario, get_scenario
from m2td3.scenarios.env import UncertainEnv
from m2td3.scenarios.force import ForceEnv, ForceScenario
from m2td3.scenarios.omega_env import OmegaEnv
from m2td3.scenarios.uncertainty import Parameter, describe_value

VECTOR_RESET_OPTIONS = ("omega", "model_omega", "reset_mask")


def scenario_of(scenario: str | Scenario | ForceScenario) -> Scenario | ForceScenario:
    if isinstance(scenario, (Scenario, ForceScenario)):
        return scenario
    return get_scenario(scenario)


def make_omega_env(scenario: Scenario | ForceScenario, render_mode: str | None = None) -> OmegaEnv:
    """The bare scenario env (no Gymnasium wrappers): a registered or a user-built scenario."""
    if isinstance(scenario, ForceScenario):
        return ForceEnv(scenario, render_mode=render_mode)
    return UncertainEnv(scenario, render_mode=render_mode)


# -- sub-envs in this process ---------------------------------------------------------------------
def gymnasium_make(
    scenario: Scenario | ForceScenario, max_episode_steps: int | None, render_mode: str | None
) -> gym.Env:
    """``gymnasium.make`` of the scenario's id, or of a generic id for a user-built scenario."""
    kwargs: dict[str, Any] = {"max_episode_steps": max_episode_steps, "render_mode": render_mode}
    registered = gym.registry.get(scenario.gym_id)
    same = registered is not None and registered.kwargs.get("scenario") in (scenario, scenario.name)
    if same:
        return gym.make(scenario.gym_id, **kwargs)
    generic = "m2td3/Uncertain-v0" if isinstance(scenario, Scenario) else "m2td3/HopperAdv-v0"
    return gym.make(generic, scenario=scenario, **kwargs)


class LocalEnvs:
    """Sub-envs stepped in this process, on one backend. Indices are local (0..n-1)."""

    def __init__(
        self,
        scenario: Scenario | ForceScenario,
        num_envs: int,
        backend: str,
        max_episode_steps: int | None,
        render_mode: str | None = None,
    ):
        self.scenario, self.backend = scenario, backend
        self.force = isinstance(scenario, ForceScenario)
        self.max_episode_steps = max_episode_steps
        self.elapsed = np.zeros(num_envs, np.int64)
        make_dynamics = get_backend(backend).dynamics
        self.dynamics: Dynamics | None = None
        if make_dynamics is None:  # the reference semantics: Gymnasium's wrappers, TimeLimit
            self.wrapped = [
                gymnasium_make(scenario, max_episode_steps, render_mode) for _ in range(num_envs)
            ]
            self.envs: list[OmegaEnv] = [cast(OmegaEnv, env.unwrapped) for env in self.wrapped]
        else:
            self.envs = [make_omega_env(scenario, render_mode) for _ in range(num_envs)]
            self.dynamics = make_dynamics(scenario, self.envs)
        # Each sub-env's ω for its next step, kept here (it changes only on reset, set_omega
        # and, for a force env, after a step that had a push): asking 32 envs costs 30 µs.
        self.current = np.array([env.omega for env in self.envs])

    def omega(self, indices: Sequence[int]) -> np.ndarray:
        return self.current[list(indices)]

    def _refresh(self, indices: Sequence[int]) -> None:
        for i in indices:
            self.current[i] = self.envs[i].omega

    def reset(
        self,
        indices: Sequence[int],
        seeds: Sequence[int | None],
        omegas: Sequence[np.ndarray | str | None],
    ) -> np.ndarray:
        """Reset sub-envs ``indices``, each with its seed and ω (``"model"``: the file's own;
        None: unchanged); their first observations."""
        self.elapsed[list(indices)] = 0
        if self.dynamics is None:
            rows = []
            for i, seed, omega in zip(indices, seeds, omegas):
                options: dict[str, Any] | None = None
                if isinstance(omega, str):
                    options = {"model_omega": True}
                elif omega is not None:
                    options = {"omega": omega}
                rows.append(self.wrapped[i].reset(seed=seed, options=options)[0])
            self._refresh(indices)
            return np.array(rows)
        for i, omega in zip(indices, omegas):
            self.envs[i].prepare_reset(omega)
        self._refresh(indices)
        return self.dynamics.reset(indices, seeds)

    def set_omega(self, indices: Sequence[int], omegas: Sequence[np.ndarray] | np.ndarray) -> None:
        for i, omega in zip(indices, omegas):
            self.envs[i].set_omega(omega)
        self._refresh(indices)

    def step(
        self, indices: Sequence[int], actions: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(obs, rewards, terminated, truncated, omega) of one step of sub-envs ``indices``."""
        omega = self.omega(indices)
        if self.dynamics is None:
            results = [self.wrapped[i].step(actions[row]) for row, i in enumerate(indices)]
            obs = np.array([r[0] for r in results])
            rewards = np.array([r[1] for r in results], np.float64)
            terminated = np.array([r[2] for r in results], bool)
            truncated = np.array([r[3] for r in results], bool)
            if self.force:  # a push lasts one step
                self._refresh(indices)
            return obs, rewards, terminated, truncated, omega
        hooks = (self._push, self._release) if self.force else (None, None)
        obs, rewards, terminated = self.dynamics.step(indices, actions, *hooks)
        if self.force:  # a push lasts one step
            self._refresh(indices)
        where = list(indices)
        self.elapsed[where] += 1
        limit = self.max_episode_steps
        truncated = (
            np.zeros(len(where), bool) if limit is None else self.elapsed[where] >= limit
        )  # gymnasium's TimeLimit
        return obs, rewards.astype(np.float64), terminated, truncated, omega

    def _push(self, i: int) -> None:
        cast(ForceEnv, self.envs[i]).apply_step_force()  # self.force: every sub-env a ForceEnv

    def _release(self, i: int) -> None:
        cast(ForceEnv, self.envs[i]).clear_step_force()

    def render(self, index: int) -> Any:
        return self.envs[index].render()

    def close(self) -> None:
        for env in getattr(self, "wrapped", self.envs):
            env.close()


# -- sub-envs in a worker process -----------------------------------------------------------------
# The .npy header of each (dtype, shape) is made and parsed once: numpy's own writer and parser
# cost ~60 µs a message more (measured), about half an environment step, at every lockstep step.
_HEADERS: dict[tuple[str, tuple[int, ...]], bytes] = {}
_PARSED: dict[bytes, tuple[tuple[int, ...], np.dtype]] = {}


def write_array(stream: Any, array: np.ndarray) -> None:
    """Write one ``.npy`` record (numpy writes straight to a file only if it can seek)."""
    array = np.ascontiguousarray(array)
    key = (array.dtype.str, array.shape)
    header = _HEADERS.get(key)
    if header is None:
        buffer = io.BytesIO()
        np.save(buffer, array, allow_pickle=False)
        header = _HEADERS[key] = buffer.getvalue()[: buffer.tell() - array.nbytes]
    stream.write(header + array.tobytes())


def read_array(stream: Any) -> np.ndarray:
    """Read one ``.npy`` record from a pipe (numpy's reader wants a seekable file)."""
    prefix = stream.read(8)  # magic string and format version
    if len(prefix) != 8 or not prefix.startswith(np.lib.format.MAGIC_PREFIX):
        raise EOFError("no .npy record")
    size = stream.read(2 if prefix[6] == 1 else 4)
    header = stream.read(int.from_bytes(size, "little"))
    parsed = _PARSED.get(header)
    if parsed is None:
        record = io.BytesIO(prefix + size + header)
        version = np.lib.format.read_magic(record)
        if version == (1, 0):
            shape, fortran, dtype = np.lib.format.read_array_header_1_0(record)
        else:
            shape, fortran, dtype = np.lib.format.read_array_header_2_0(record)
        if dtype.hasobject or fortran:
            raise ValueError("only plain C-ordered arrays are exchanged")
        parsed = _PARSED[header] = (shape, dtype)
    shape, dtype = parsed
    count = int(np.prod(shape)) * dtype.itemsize
    data = stream.read(count)
    if len(data) != count:
        raise EOFError("truncated array")
    return np.frombuffer(data, dtype=dtype).reshape(shape).copy()


def scenario_to_json(scenario: Scenario | ForceScenario) -> dict[str, Any]:
    """A scenario as JSON (a user-built one included), for a worker process."""
    if isinstance(scenario, ForceScenario):
        return {"kind": "force", **dataclasses.asdict(scenario)}
    return {
        "kind": "model",
        "name": scenario.name,
        "base_env_id": scenario.base_env_id,
        "parameters": [dataclasses.asdict(p) for p in scenario.parameters],
        "base_kwargs": scenario.base_kwargs,
        "note": scenario.note,
        "budget": scenario.budget,
    }


def scenario_from_json(data: dict[str, Any]) -> Scenario | ForceScenario:
    data = dict(data)
    if data.pop("kind") == "force":
        data["axes"] = tuple(data["axes"])
        return ForceScenario(**data)
    parameters = tuple(Parameter(**p) for p in data.pop("parameters"))
    return Scenario(parameters=parameters, **data)


def _omega_to_json(omega: np.ndarray | str | None) -> Any:
    return omega if omega is None or isinstance(omega, str) else np.asarray(omega).tolist()


def _omega_from_json(omega: Any) -> np.ndarray | str | None:
    return omega if omega is None or isinstance(omega, str) else np.asarray(omega, np.float64)


def worker_main() -> None:
    """A worker process: ``m2td3.scenarios.worker`` (started by :func:`m2td3.children.start`).

    Protocol on stdin/stdout (no pickle): one JSON line with the scenario and the slice's size
    and backend; then JSON lines ``{"op": "reset" | "set_omega", ...}`` (a reset is answered by
    the observations and ω rows as ``.npy`` records) and steps, ``b"S\\n"`` followed by the
    indices and the actions as ``.npy`` records, answered by one record of observations,
    rewards, flags and ω. EOF on stdin ends it; Ctrl-C is the parent's to handle.
    """
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the parent stops us by closing the pipe
    source, sink = sys.stdin.buffer, sys.stdout.buffer
    line = source.readline()
    if not line:
        return  # the parent stopped before it sent the setup
    setup = json.loads(line)
    envs = LocalEnvs(
        scenario_from_json(setup["scenario"]),
        setup["num_envs"],
        setup["backend"],
        setup["max_episode_steps"],
    )
    try:
        while line := source.readline():
            if line == b"S\n":
                indices = read_array(source).tolist()  # Python ints, as a JSON message gives
                obs, rewards, terminated, truncated, omega = envs.step(indices, read_array(source))
                record = np.column_stack(
                    [obs, rewards, terminated, truncated, omega, envs.omega(indices)]
                )
                write_array(sink, record.astype(np.float64))
                sink.flush()
                continue
            message = json.loads(line)
            indices = message["indices"]
            omegas = [_omega_from_json(w) for w in message["omegas"]]
            if message["op"] == "reset":
                write_array(sink, envs.reset(indices, message["seeds"], omegas))
                write_array(sink, envs.omega(indices))
                sink.flush()
            else:
                envs.set_omega(indices, np.asarray(omegas, np.float64))
    except EOFError:
        pass  # the parent stopped in the middle (an error or an interrupt)
    except BrokenPipeError:
        children.parent_gone()
    finally:
        envs.close()


class RemoteEnvs:
    """The parent's handle on a worker process hosting one slice's :class:`LocalEnvs`."""

    def __init__(
        self,
        scenario: Scenario | ForceScenario,
        num_envs: int,
        backend: str,
        max_episode_steps: int | None,
        dims: tuple[int, int],
    ):
        self.proc = children.start(
            "m2td3.scenarios.worker", stdin=subprocess.PIPE, stdout=subprocess.PIPE
        )
        self.stdin, self.stdout = children.piped(self.proc)
        self.obs_dim, self.omega_dim = dims
        self._send_line(
            {
                "scenario": scenario_to_json(scenario),
                "num_envs": num_envs,
                "backend": backend,
                "max_episode_steps": max_episode_steps,
            }
        )
        self._omega_now: np.ndarray | None = None

    def _died(self, error: Exception) -> M2TD3Error:
        return M2TD3Error(f"an environment worker died (exit code {self.proc.poll()}): {error}")

    def _send(self, payload: bytes, *arrays: np.ndarray) -> None:
        try:
            self.stdin.write(payload)
            for array in arrays:
                write_array(self.stdin, array)
            self.stdin.flush()
        except OSError as error:
            raise self._died(error) from None

    def _send_line(self, message: dict[str, Any]) -> None:
        self._send((json.dumps(message) + "\n").encode())

    def _read(self) -> np.ndarray:
        try:
            return read_array(self.stdout)
        except (ValueError, EOFError, OSError) as error:
            raise self._died(error) from None

    def reset(self, indices, seeds, omegas) -> np.ndarray:
        self.start_reset(indices, seeds, omegas)
        return self.finish_reset()

    def start_reset(self, indices, seeds, omegas) -> None:
        self._send_line(
            {
                "op": "reset",
                "indices": [int(i) for i in indices],
                "seeds": [None if s is None else int(s) for s in seeds],
                "omegas": [_omega_to_json(w) for w in omegas],
            }
        )

    def finish_reset(self) -> np.ndarray:
        obs = self._read()
        self._omega_now = self._read()
        return obs

    def omega_after(self) -> np.ndarray:
        assert self._omega_now is not None  # read with every reset's and step's answer
        return self._omega_now

    def set_omega(self, indices, omegas) -> None:
        self._send_line(
            {
                "op": "set_omega",
                "indices": [int(i) for i in indices],
                "omegas": [_omega_to_json(w) for w in omegas],
            }
        )

    def start_step(self, indices: np.ndarray, actions: np.ndarray) -> None:
        self._send(b"S\n", np.asarray(indices, np.int64), actions)

    def finish_step(self) -> tuple[np.ndarray, ...]:
        record = self._read()
        n, d = self.obs_dim, self.omega_dim
        self._omega_now = record[:, n + 3 + d :]
        return (
            record[:, :n],
            record[:, n],
            record[:, n + 1] > 0.5,
            record[:, n + 2] > 0.5,
            record[:, n + 3 : n + 3 + d],
        )

    def close(self) -> None:
        children.end(self.proc)  # EOF on its stdin ends it


# -- the vector env -------------------------------------------------------------------------------
def _is_seed(value: object) -> bool:
    """What ``gymnasium.Env.reset(seed=...)`` takes for one env: an int >= 0 (numpy's too)."""
    return isinstance(value, int | np.integer) and not isinstance(value, bool) and bool(value >= 0)


class OmegaVectorEnv(VectorEnv):
    """``num_envs`` sub-envs of one scenario, each with its own ω (see the module docstring)."""

    metadata: dict[str, Any] = {  # noqa: RUF012 (Gymnasium's attribute)
        "autoreset_mode": AutoresetMode.DISABLED,
        "render_modes": ["rgb_array", "depth_array"],
    }

    def __init__(
        self,
        num_envs: int = 1,
        scenario: str | Scenario | ForceScenario | None = None,
        backend: str | None = None,
        workers: int = 1,
        max_episode_steps: int | None = MAX_EPISODE_STEPS,
        render_mode: str | None = None,
    ):
        if scenario is None:
            raise M2TD3Error("OmegaVectorEnv needs a scenario (a name or a Scenario object)")
        if isinstance(num_envs, bool) or not isinstance(num_envs, int) or num_envs < 1:
            raise M2TD3Error(f"num_envs must be an integer >= 1, got {num_envs!r}")
        if isinstance(workers, bool) or not isinstance(workers, int) or workers < 1:
            raise M2TD3Error(f"workers must be an integer >= 1, got {workers!r}")
        self.scenario = scenario_of(scenario)
        chosen = choose_backend(backend, self.scenario)
        self.backend = chosen.name
        self.num_envs = num_envs
        self.render_mode = render_mode
        self.max_episode_steps = max_episode_steps
        workers = min(workers, num_envs)
        if chosen.check_vector is not None:
            chosen.check_vector(workers, render_mode)
        if render_mode is not None and workers > 1:
            raise M2TD3Error("render_mode needs workers=1 (frames are drawn in this process)")
        self.slices = [s for s in np.array_split(np.arange(num_envs), workers) if len(s)]
        self.parts: list[LocalEnvs | RemoteEnvs] = []
        if len(self.slices) == 1:
            local = LocalEnvs(self.scenario, num_envs, self.backend, max_episode_steps, render_mode)
            self.parts.append(local)
            probe, model_omega = local.envs[0], local.omega([0])[0]
        else:
            probe = make_omega_env(self.scenario)
            model_omega = probe.omega
            probe.close()
        self.uncertainty_set = probe.uncertainty_set
        # MuJoCo envs' Boxes (their shapes known, unlike a gym.Space's).
        self.single_observation_space: Box = cast(Box, probe.observation_space)
        self.single_action_space: Box = cast(Box, probe.action_space)
        dims = (self.single_observation_space.shape[0], self.uncertainty_set.dim)
        try:
            for part in self.slices if len(self.slices) > 1 else []:
                self.parts.append(
                    RemoteEnvs(self.scenario, len(part), self.backend, max_episode_steps, dims)
                )
        except BaseException:
            self.close()
            raise
        self.observation_space = batch_space(self.single_observation_space, num_envs)
        self.action_space = batch_space(self.single_action_space, num_envs)
        self.obs = np.zeros((num_envs, *self.single_observation_space.shape))
        self._omega = np.tile(model_omega, (num_envs, 1))  # the model file's own value
        self.done = np.ones(num_envs, bool)  # a sub-env steps only once it has been reset
        # Gymnasium's OrderEnforcing, which every gymnasium.make env has: no step or render
        # before the first reset. After it, a sub-env that was never reset is like one whose
        # episode ended (not stepped, infos["stepped"] false): the evaluation's last wave
        # relies on that.
        self._has_reset = False
        self.closed = False

    @property
    def omega(self) -> np.ndarray:
        """The ω of each sub-env for its next step, shape ``(num_envs, d)`` (a copy)."""
        return self._omega.copy()

    # -- input checks (here, so that a worker never sees a bad ω) ---------------------------------
    def _mask(self, mask: Any, what: str) -> np.ndarray:
        if mask is None:
            return np.ones(self.num_envs, bool)
        array = np.asarray(mask)
        if array.dtype != bool or array.shape not in ((), (self.num_envs,)):
            raise M2TD3Error(
                f"{what} must be a boolean array of shape ({self.num_envs},), got {array.dtype} "
                f"{array.shape}"
            )
        return np.broadcast_to(array, (self.num_envs,)).copy()

    def _rows(self, omega: Any, where: np.ndarray) -> dict[int, np.ndarray]:
        """Validated ω rows of the sub-envs in ``where``: ``(num_envs, d)`` or one ``(d,)``,
        under the single env's rules for each entry (``UncertaintySet.validate_rows``)."""
        rows = self.uncertainty_set.validate_rows(omega, self.num_envs, where)
        return {int(i): rows[i] for i in np.flatnonzero(where)}

    def _seeds(self, seed: Any) -> list[int | None]:
        """One seed per sub-env. Gymnasium's seeding takes non-negative ints only, so anything
        else (1.5, "7", True) is refused here rather than truncated by ``int()`` or failing
        deep inside a sub-env's reset."""
        usage = (
            f"seed must be a non-negative int (sub-env i gets seed + i), a list of "
            f"{self.num_envs} (one per sub-environment, each a non-negative int or None) or None"
        )
        if seed is None:
            return [None] * self.num_envs
        if _is_seed(seed):
            return [int(seed) + i for i in range(self.num_envs)]
        try:
            if isinstance(seed, str | bytes | Mapping):  # iterable, but not a list of seeds
                raise TypeError
            seeds = list(seed)
        except TypeError:
            raise M2TD3Error(f"{usage}, got {describe_value(seed)}") from None
        if len(seeds) != self.num_envs or not all(s is None or _is_seed(s) for s in seeds):
            raise M2TD3Error(f"{usage}, got {describe_value(seed)}")
        return [None if s is None else int(s) for s in seeds]

    # -- the VectorEnv API -------------------------------------------------------------------
    def reset(
        self,
        *,
        seed: int | Sequence[int | None] | None = None,
        options: dict[str, Any] | None = None,
    ) -> tuple[np.ndarray, dict[str, Any]]:
        options = dict(options or {})
        unknown = sorted(set(options) - set(VECTOR_RESET_OPTIONS))
        if unknown:
            raise M2TD3Error(
                f"unknown reset option(s) {', '.join(map(repr, unknown))}; OmegaVectorEnv takes "
                + ", ".join(map(repr, VECTOR_RESET_OPTIONS))
            )
        where = self._mask(options.get("reset_mask"), "reset_mask")
        model = self._mask(options.get("model_omega", False), "model_omega") & where
        given = where & ~model
        rows = self._rows(options["omega"], given) if "omega" in options else {}
        seeds = self._seeds(seed)
        plan = []
        for part, local in zip(self.parts, self.slices):
            picked = [int(i) for i in local if where[i]]
            if not picked:
                continue
            omegas = ["model" if model[i] else rows.get(i) for i in picked]
            offset = int(local[0])
            indices = [i - offset for i in picked]
            if isinstance(part, RemoteEnvs):
                part.start_reset(indices, [seeds[i] for i in picked], omegas)
            plan.append((part, picked, indices, omegas))
        for part, picked, indices, omegas in plan:
            if isinstance(part, RemoteEnvs):
                self.obs[picked] = part.finish_reset()
                self._omega[picked] = part.omega_after()
            else:
                self.obs[picked] = part.reset(indices, [seeds[i] for i in picked], omegas)
                self._omega[picked] = part.omega(indices)
        self.done[where] = False
        self._has_reset = self._has_reset or bool(where.any())
        return self.obs.copy(), {"omega": self._omega.copy()}

    def set_omega(self, omega: Any, mask: Any = None) -> None:
        """ω from the next step on (force envs: the next step's push only), for the sub-envs in
        ``mask`` (all by default)."""
        where = self._mask(mask, "mask")
        rows = self._rows(omega, where)
        for part, local in zip(self.parts, self.slices):
            picked = [int(i) for i in local if where[i]]
            if picked:
                offset = int(local[0])
                part.set_omega([i - offset for i in picked], [rows[i] for i in picked])
                self._omega[picked] = np.array([rows[i] for i in picked])

    def step(
        self, actions: Any
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict[str, Any]]:
        actions = np.asarray(actions)
        expected = (self.num_envs, *self.single_action_space.shape)
        if actions.shape != expected:  # bad input first: it is wrong whatever the env's state
            raise M2TD3Error(f"actions must have shape {expected}, got {actions.shape}")
        if not self._has_reset:
            raise ResetNeeded("Cannot call env.step() before calling env.reset()")
        n = self.num_envs
        rewards = np.zeros(n)
        terminated, truncated = np.zeros(n, bool), np.zeros(n, bool)
        step_omega = self._omega.copy()
        stepped = ~self.done
        plan = []
        for part, local in zip(self.parts, self.slices):
            picked = local[stepped[local]]
            if not len(picked):
                continue
            indices = picked - local[0]
            if isinstance(part, RemoteEnvs):
                part.start_step(indices, actions[picked])
            plan.append((part, picked, indices))
        for part, picked, indices in plan:
            if isinstance(part, RemoteEnvs):
                obs, reward, term, trunc, omega = part.finish_step()
                self._omega[picked] = part.omega_after()
            else:
                obs, reward, term, trunc, omega = part.step(indices, actions[picked])
                self._omega[picked] = part.omega(indices)
            self.obs[picked] = obs
            rewards[picked] = reward
            terminated[picked], truncated[picked] = term, trunc
            step_omega[picked] = omega
        self.done |= terminated | truncated
        infos = {"omega": step_omega, "stepped": stepped}
        if isinstance(self.scenario, ForceScenario):
            infos["force"] = step_omega.copy()
        return self.obs.copy(), rewards, terminated, truncated, infos

    def render(self) -> tuple[Any, ...] | None:
        if self.render_mode is None:
            return None
        if not self._has_reset:
            raise ResetNeeded("Cannot call env.render() before calling env.reset()")
        (part,) = self.parts
        assert isinstance(part, LocalEnvs)  # render_mode needs workers=1 (checked when made)
        return tuple(part.render(i) for i in range(self.num_envs))

    def __enter__(self) -> OmegaVectorEnv:
        return self

    def __exit__(self, *exc_info: object) -> None:
        self.close()

    def close_extras(self, **kwargs: Any) -> None:
        for part in getattr(self, "parts", []):
            part.close()
