"""How far the ``mjx`` backend is from ``native``, per family: the measurement behind
docs/scenarios.md's tolerances, tested here at CI's size and run in full as a script:

    python tests/test_mjx_agreement.py [--steps 200] [--scenarios Hopper-3 ...]

Four sub-envs on each backend at Ω's lower bound, its upper bound, the reference (clipped into
Ω) and an interior point, random actions (10% beyond the action box, so MuJoCo's ctrl clamping
is exercised), the same seeds. Two passes of ``steps`` steps:

- **free**: each backend runs on its own (what a user gets). float32 differences grow where
  the dynamics amplify them (HalfCheetah flipping over at low friction), so there the free pass
  is held to the tolerance only over its first :data:`FREE_HORIZON` steps;
- **forced**: before every step the mjx sub-envs are put in the native sub-envs' state (qpos,
  qvel, the solver's warm start), so each step's difference is that of one step of the two
  implementations: the restated observations, rewards and termination, and MJX's physics in
  float32 against MuJoCo's in float64.

A row whose episode ended on either backend is reset on both, with the next seeds (so resets
to a masked subset are compared too); an episode that ended on one backend only is counted in
``ended_apart``, which must be 0.
"""

from __future__ import annotations

import argparse
import json
from dataclasses import dataclass

import numpy as np
import pytest

from m2td3.scenarios import OmegaVectorEnv, Parameter, Scenario, get_scenario

#: The rows of every comparison, in this order.
ROWS = ("low", "high", "reference", "interior")
#: A user scenario on Swimmer (no catalogue scenario is built on it): the family's check.
SWIMMER = Scenario(
    "SwimmerMidMass", "Swimmer-v5", (Parameter("mid mass", "mass", "mid", 10.0, 60.0),)
)
#: One scenario per family covered, each with every parameter of the family's largest Ω.
FAMILY_SCENARIOS = ("HalfCheetah-3", "Hopper-3", "InvertedPendulum-2", SWIMMER.name, "Walker-3")
#: The largest difference allowed (observation entry, reward) in either pass: docs/scenarios.md.
OBS_TOLERANCE, REWARD_TOLERANCE = 1e-2, 1e-3
#: Steps of the free pass held to the tolerance, where the dynamics amplify float32 differences.
FREE_HORIZON = {"HalfCheetah-3": 10}
STEPS = 200


def scenario_named(name: str) -> Scenario:
    return SWIMMER if name == SWIMMER.name else get_scenario(name)


@dataclass
class Pass:
    """The differences of one pass: ``obs_by_step[t]`` the largest observation entry apart at
    step t (t = 0: the reset), ``obs`` and ``reward`` the largest per row (``ROWS``)."""

    obs_by_step: np.ndarray
    reward_by_step: np.ndarray
    obs: np.ndarray
    reward: np.ndarray
    ended_apart: int

    def until(self, horizon: int | None) -> tuple[float, float]:
        """The largest (observation, reward) difference over the first ``horizon`` steps."""
        end = None if horizon is None else horizon + 1
        return float(self.obs_by_step[:end].max()), float(self.reward_by_step[:end].max())

    def as_json(self) -> dict:
        return {
            "obs": dict(zip(ROWS, self.obs.tolist())),
            "reward": dict(zip(ROWS, self.reward.tolist())),
            "ended_apart": self.ended_apart,
            "steps": len(self.obs_by_step) - 1,
        }


def _omegas(scenario: Scenario) -> np.ndarray:
    u = scenario.uncertainty_set
    reference = np.clip(u.reference, u.low, u.high)
    return np.array([u.low, u.high, reference, u.low + 0.37 * (u.high - u.low)])


def _force_state(native_env: OmegaVectorEnv, mjx_env: OmegaVectorEnv) -> None:
    """The mjx sub-envs in the native sub-envs' state (rounded to float32)."""
    import jax.numpy as jnp

    datas = native_env.parts[0].dynamics.datas
    dynamics = mjx_env.parts[0].dynamics

    def stacked(name: str):
        return jnp.asarray(np.stack([getattr(d, name) for d in datas]), jnp.float32)

    dynamics.data = dynamics.data.replace(
        qpos=stacked("qpos"), qvel=stacked("qvel"), qacc_warmstart=stacked("qacc_warmstart")
    )


def run_pass(
    envs: dict[str, OmegaVectorEnv], scenario: Scenario, steps: int, seed: int, forced: bool
) -> Pass:
    omegas = _omegas(scenario)
    n = len(omegas)
    space = envs["native"].single_action_space
    rng = np.random.default_rng(seed)
    first = {b: e.reset(seed=seed, options={"omega": omegas})[0] for b, e in envs.items()}
    obs_rows = np.abs(first["native"] - first["mjx"]).max(axis=1)
    reward_rows = np.zeros(n)
    obs_by_step, reward_by_step = [obs_rows.max()], [0.0]
    next_seed, ended_apart = seed + n, 0
    for _ in range(steps):
        if forced:
            _force_state(envs["native"], envs["mjx"])
        actions = rng.uniform(1.1 * space.low, 1.1 * space.high, (n, *space.shape))
        native_step = envs["native"].step(actions.astype(np.float32))
        mjx_step = envs["mjx"].step(actions.astype(np.float32))
        obs_apart = np.abs(native_step[0] - mjx_step[0]).max(axis=1)
        reward_apart = np.abs(native_step[1] - mjx_step[1])
        obs_rows = np.maximum(obs_rows, obs_apart)
        reward_rows = np.maximum(reward_rows, reward_apart)
        obs_by_step.append(obs_apart.max())
        reward_by_step.append(reward_apart.max())
        ended_native = native_step[2] | native_step[3]
        ended_mjx = mjx_step[2] | mjx_step[3]
        ended_apart += int((ended_native != ended_mjx).sum())
        ended = ended_native | ended_mjx
        if ended.any():
            seeds = [next_seed + i for i in range(n)]
            next_seed += n
            for env in envs.values():
                env.reset(seed=seeds, options={"omega": omegas, "reset_mask": ended})
    return Pass(np.array(obs_by_step), np.array(reward_by_step), obs_rows, reward_rows, ended_apart)


def measure(name: str, steps: int, seed: int = 0) -> dict[str, Pass]:
    """The free and forced passes of ``steps`` steps on scenario ``name`` (one compile)."""
    scenario = scenario_named(name)
    envs = {b: OmegaVectorEnv(len(ROWS), scenario, backend=b) for b in ("native", "mjx")}
    try:
        return {
            "free": run_pass(envs, scenario, steps, seed, forced=False),
            "forced": run_pass(envs, scenario, steps, seed, forced=True),
        }
    finally:
        for env in envs.values():
            env.close()


# Long agreement runs (a minute or more a family: XLA compiles one step program each), run by
# make test-long and CI; the fast suite keeps tests/test_mjx.py's bit-for-bit start states.
@pytest.mark.long
@pytest.mark.parametrize("name", FAMILY_SCENARIOS)
def test_mjx_agrees_with_native_within_the_stated_tolerance(name):
    passes = measure(name, STEPS)
    for kind, horizon in (("forced", None), ("free", FREE_HORIZON.get(name))):
        obs, reward = passes[kind].until(horizon)
        assert obs <= OBS_TOLERANCE, f"{kind}: observations {obs:.2e} apart"
        assert reward <= REWARD_TOLERANCE, f"{kind}: rewards {reward:.2e} apart"
        assert passes[kind].ended_apart == 0, f"{kind}: episodes ended at different steps"
    # the reset observations: the same start states, rounded to float32
    assert passes["free"].obs_by_step[0] <= 1e-5


def _row(values: np.ndarray) -> str:
    return " ".join(f"{v:.1e}" for v in values)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=STEPS)
    parser.add_argument("--scenarios", nargs="+", default=list(FAMILY_SCENARIOS))
    args = parser.parse_args()
    table = {}
    for name in args.scenarios:
        passes = measure(name, args.steps)
        table[name] = {kind: p.as_json() for kind, p in passes.items()}
        free = passes["free"].obs_by_step
        diverged = np.flatnonzero(free > OBS_TOLERANCE)
        table[name]["free"]["first_step_beyond_tolerance"] = (
            int(diverged[0]) if len(diverged) else None
        )
        for kind, p in passes.items():
            print(
                f"{name:20s} {kind:6s} obs {p.obs.max():.1e} reward {p.reward.max():.1e} "
                f"ended apart {p.ended_apart}; per row ({', '.join(ROWS)}): obs {_row(p.obs)}, "
                f"reward {_row(p.reward)}",
                flush=True,
            )
        print(f"{name:20s} free pass first beyond tolerance at step "
              f"{table[name]['free']['first_step_beyond_tolerance']}", flush=True)  # fmt: skip
    print(json.dumps({"steps": args.steps, "agreement": table}))


if __name__ == "__main__":
    main()
