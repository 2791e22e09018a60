"""Env-steps/s of a grid evaluation per backend and wave size, next to the raw MuJoCo rate.

    python benchmarks/eval_throughput.py [--scenario HalfCheetah-2] [--points 10] [--episodes 30]
        [--workers N] [--backends native,gymnasium] [--wave-sizes 16,32,64,128,all]
        [--engines workers,lockstep] [--rounds 1] [--raw-seconds 5] [--no-replay]

The policy is an actor network with random weights (the same forward pass as a trained one): the
untrained checkpoint of a run folder made in a temporary folder, so that it can be rebuilt in the
evaluation's workers. Engine ``workers`` is the default for such a policy (each worker process
runs whole waves with its own copy); ``lockstep`` calls the same policy in this process, the
workers stepping in lockstep (what any other function gets).
The raw rate steps bare ``mujoco.mj_step`` with the scenario's frame skip in one process per
worker, round-robin over as many resident models as the evaluation keeps per worker (the wave
size), with actions drawn uniformly from the box (a moving robot steps slower than one at rest), so
it is the ceiling for stepping the same environments. A second raw rate replays the evaluated
policy's own actions (recorded on as many grid episodes as the evaluation keeps resident) through
bare ``mj_step``: the same physics as the evaluation's (a policy's actions make contacts costlier
than uniform ones), without the policy or the engine. ``all`` is a wave holding every episode at
once (the engine before waves). Each round measures, for every wave size in turn, the raw rates,
the evaluation and the raw rates again, so that on a shared or loaded machine each ratio compares
rates measured under the same conditions. Besides wall-clock rates it reports CPU time per step
(the evaluation's: this process and its workers; the raw loop's), which a loaded machine disturbs
much less. Figures are medians over rounds; every evaluation must return the same bits.
The last line is JSON.
"""

from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import os
import platform
import resource
import statistics
import subprocess
import sys
import time

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("XLA_FLAGS", "--xla_cpu_multi_thread_eigen=false")


def _raw_worker(scenario: str, seconds: float, resident: int, queue) -> None:
    import mujoco
    import numpy as np

    from m2td3.scenarios.env import UncertainEnv

    envs = [UncertainEnv(scenario) for _ in range(resident)]
    skip = envs[0].base.unwrapped.frame_skip
    for env in envs:
        env.reset(seed=0)
    # Actions like a policy's (uniform in the box, drawn beforehand): a robot at rest (zero
    # control) has fewer contacts and steps faster than one that moves.
    low, high = envs[0].action_space.low, envs[0].action_space.high
    table = np.random.default_rng(0).uniform(low, high, size=(1024, len(low)))
    steps, start, cpu_start = 0, time.perf_counter(), time.process_time()
    while time.perf_counter() - start < seconds:
        for env in envs:
            env.data.ctrl[:] = table[steps % 1024]
            mujoco.mj_step(env.model, env.data, nstep=skip)
            if env.data.time > 20:
                mujoco.mj_resetData(env.model, env.data)
            steps += 1
    queue.put((steps, time.perf_counter() - start, time.process_time() - cpu_start))


def record_policy_actions(act, scenario: str, points: int, episodes: int, path: str) -> None:
    """The policy's own actions on ``episodes`` of the grid's episodes (one per point in turn,
    from the protocol's seeds), with each episode's ω, start state and length: what
    :func:`_replay_worker` steps bare."""
    import numpy as np

    from m2td3.evaluation.engine import rollout_seed
    from m2td3.scenarios.env import UncertainEnv
    from m2td3.scenarios.vector import OmegaVectorEnv

    grid = UncertainEnv(scenario).uncertainty_set.grid(points)
    omegas = np.array([grid[i % len(grid)] for i in range(episodes)])
    seeds = [rollout_seed(0, i % len(grid), i // len(grid)) for i in range(episodes)]
    with OmegaVectorEnv(episodes, scenario) as envs:
        obs, _ = envs.reset(seed=seeds, options={"omega": omegas})
        datas = [env.data for env in envs.parts[0].envs]
        start = np.array([np.concatenate((d.qpos, d.qvel)) for d in datas])
        actions, lengths = [], np.zeros(episodes, np.int64)
        while not envs.done.all():
            actions.append(np.asarray(act(obs), np.float64))
            obs, _, _, _, infos = envs.step(actions[-1])
            lengths += infos["stepped"]
    np.savez(path, omegas=omegas, start=start, actions=np.array(actions), lengths=lengths)


def _replay_worker(scenario: str, seconds: float, path: str, part: int, parts: int, queue) -> None:
    """Bare ``mj_step`` of recorded episodes (this process's share of them, all resident):
    the same physics as the evaluation's, without the policy or the engine."""
    import mujoco
    import numpy as np

    from m2td3.scenarios.env import UncertainEnv

    recorded = np.load(path)
    mine = np.arange(len(recorded["lengths"]))[part::parts]
    envs = [UncertainEnv(scenario) for _ in mine]
    skip = envs[0].base.unwrapped.frame_skip
    nq = envs[0].model.nq
    actions, lengths, start = recorded["actions"], recorded["lengths"][mine], recorded["start"]

    def restart(k: int) -> None:
        env = envs[k]
        mujoco.mj_resetData(env.model, env.data)
        env.data.qpos[:], env.data.qvel[:] = start[mine[k], :nq], start[mine[k], nq:]
        mujoco.mj_forward(env.model, env.data)

    for k, env in enumerate(envs):
        env.reset(seed=0, options={"omega": recorded["omegas"][mine[k]]})
        restart(k)
    t = np.zeros(len(mine), np.int64)
    steps, begin, cpu_start = 0, time.perf_counter(), time.process_time()
    while time.perf_counter() - begin < seconds:
        for k, env in enumerate(envs):
            env.data.ctrl[:] = actions[t[k], mine[k]]
            mujoco.mj_step(env.model, env.data, nstep=skip)
            t[k] += 1
            if t[k] == lengths[k]:
                t[k] = 0
                restart(k)
            steps += 1
    queue.put((steps, time.perf_counter() - begin, time.process_time() - cpu_start))


def raw_rate(
    scenario: str,
    processes: int,
    seconds: float = 5.0,
    resident: int = 1,
    replay: str | None = None,
) -> tuple[float, float]:
    """Steps/s of all processes together (each over ``resident`` models; with ``replay``, the
    episodes recorded there, shared out), and CPU s per step."""
    context = mp.get_context("spawn")
    queue = context.Queue()
    procs = [
        context.Process(
            target=_raw_worker if replay is None else _replay_worker,
            args=(
                (scenario, seconds, resident, queue)
                if replay is None
                else (scenario, seconds, replay, part, processes, queue)
            ),
        )
        for part in range(processes)
    ]
    for p in procs:
        p.start()
    results = [queue.get() for _ in procs]
    for p in procs:
        p.join()
    steps = sum(r[0] for r in results)
    return sum(r[0] / r[1] for r in results), sum(r[2] for r in results) / steps


def _cpu_seconds() -> float:
    """CPU time of this process and of its finished children (the evaluation's workers)."""
    own, children = (
        resource.getrusage(resource.RUSAGE_SELF),
        resource.getrusage(resource.RUSAGE_CHILDREN),
    )
    return own.ru_utime + own.ru_stime + children.ru_utime + children.ru_stime


def _wave_sizes(text: str) -> list[int | None]:
    """``16,32,all`` -> [16, 32, None]; None is one wave with every episode."""
    sizes: list[int | None] = []
    for item in text.split(","):
        item = item.strip()
        if item == "all":
            sizes.append(None)
        elif item.isdigit() and int(item) >= 1:
            sizes.append(int(item))
        else:
            raise argparse.ArgumentTypeError(
                f"wave sizes are integers >= 1 or 'all', comma-separated; got {item!r}"
            )
    return sizes


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenario", default="HalfCheetah-2")
    parser.add_argument("--points", type=int, default=10)
    parser.add_argument("--episodes", type=int, default=30)
    parser.add_argument("--workers", type=int, default=None, help="default: one per core")
    parser.add_argument("--wave-sizes", type=_wave_sizes, default=None, help="default: engine's")
    parser.add_argument("--backends", default="native,gymnasium", help="vector env backends")
    parser.add_argument("--engines", default="workers,lockstep", help="workers and/or lockstep")
    parser.add_argument("--rounds", type=int, default=1)
    parser.add_argument("--raw-seconds", type=float, default=5.0)
    parser.add_argument(
        "--no-replay",
        action="store_true",
        help="skip the second raw rate (bare mj_step replaying the policy's own actions)",
    )
    args = parser.parse_args()

    import tempfile

    import numpy as np

    from m2td3.evaluation.engine import DEFAULT_WAVE_SIZE, POLICY_BLOCK, default_workers
    from m2td3.evaluation.grid import evaluate_policy
    from m2td3.run_folder import TrainConfig, load_policy
    from m2td3.scenarios import get_scenario
    from m2td3.scenarios.env import UncertainEnv
    from m2td3.scenarios.vector import default_backend
    from m2td3.training.loop import train

    env = UncertainEnv(args.scenario)
    folder = tempfile.mkdtemp(prefix="eval_throughput_")
    untrained = TrainConfig.create(  # warm-up only: the actor keeps its random initial weights
        args.scenario, "td3", steps=200, checkpoint_interval=200, overrides={"start_steps": 200}
    )
    train(untrained, f"{folder}/run")
    shippable = load_policy(f"{folder}/run")

    def act(obs):  # the same policy, as a plain function: the lockstep engine
        return shippable(obs)

    policies = {"workers": shippable, "lockstep": act}
    engines = [e for e in args.engines.split(",") if e]
    if not set(engines) <= set(policies):
        raise SystemExit(f"--engines takes workers and/or lockstep, got {args.engines!r}")

    workers = args.workers or default_workers()
    sizes = args.wave_sizes or [DEFAULT_WAVE_SIZE, None]
    n_episodes = len(env.uncertainty_set.grid(args.points)) * args.episodes + args.episodes
    act(np.zeros((min(POLICY_BLOCK, n_episodes), env.observation_space.shape[0])))  # compile
    replay = None
    if not args.no_replay:  # the policy's actions on the first waves' worth of grid episodes
        recorded = max(min(w or n_episodes, -(-n_episodes // workers)) for w in sizes)
        replay = f"{folder}/actions.npz"
        record_policy_actions(act, args.scenario, args.points, recorded * workers, replay)
    load_before = os.getloadavg()
    measured: dict[str, list[dict[str, float]]] = {}
    reference = None
    backends = [b for b in args.backends.split(",") if b]
    configurations = [(e, b, size) for e in engines for b in backends for size in sizes]
    for _ in range(args.rounds):
        for engine, backend, size in configurations:
            wave = size if size is not None else n_episodes
            resident = min(wave, -(-n_episodes // workers))
            raw_before, raw_cpu_before = raw_rate(
                args.scenario, workers, args.raw_seconds, resident
            )
            if replay:
                replay_before, replay_cpu_before = raw_rate(
                    args.scenario, workers, args.raw_seconds, replay=replay
                )
            start, cpu_start = time.perf_counter(), _cpu_seconds()
            result = evaluate_policy(
                policies[engine],
                args.scenario,
                args.points,
                args.episodes,
                workers=workers,
                wave_size=wave,
                backend=backend,
            )
            elapsed, cpu = time.perf_counter() - start, _cpu_seconds() - cpu_start
            raw_after, raw_cpu_after = raw_rate(args.scenario, workers, args.raw_seconds, resident)
            if replay:
                replay_after, replay_cpu_after = raw_rate(
                    args.scenario, workers, args.raw_seconds, replay=replay
                )
            if reference is None:
                reference = result.returns
            if not np.array_equal(result.returns, reference):
                raise SystemExit(
                    f"{engine}, {backend}, wave {size}: returns differ from the first evaluation"
                )
            steps = int(result.lengths.sum() + result.reference_lengths.sum())
            raw = (raw_before + raw_after) / 2  # the raw rate bracketing this evaluation
            raw_cpu = (raw_cpu_before + raw_cpu_after) / 2
            run = {
                "eval": steps / elapsed,
                "raw": raw,
                "ratio": steps / elapsed / raw,
                "eval_cpu_us": cpu / steps * 1e6,
                "raw_cpu_us": raw_cpu * 1e6,
                "cpu_ratio": raw_cpu / (cpu / steps),
            }
            if replay:
                replayed = (replay_before + replay_after) / 2
                replayed_cpu = (replay_cpu_before + replay_cpu_after) / 2
                run["replay"] = replayed
                run["replay_ratio"] = steps / elapsed / replayed
                run["replay_cpu_us"] = replayed_cpu * 1e6
                run["replay_cpu_ratio"] = replayed_cpu / (cpu / steps)
            label = f"{engine}/{backend}/" + ("all" if size is None else str(size))
            measured.setdefault(label, []).append(run)
            print(
                f"{label:>23}: {run['eval']:9,.0f} env-steps/s ({steps:,} steps in "
                f"{elapsed:.1f} s); raw MuJoCo {raw:9,.0f} steps/s on {workers} processes "
                f"(before {raw_before:,.0f}, after {raw_after:,.0f}); ratio {run['ratio']:.0%}; "
                f"CPU per step {run['eval_cpu_us']:.1f} µs vs raw {run['raw_cpu_us']:.1f} µs "
                f"(CPU ratio {run['cpu_ratio']:.0%})"
                + (
                    f"; bare replay of the policy's actions {run['replay']:,.0f} steps/s, "
                    f"{run['replay_cpu_us']:.1f} µs (ratio {run['replay_ratio']:.0%}, CPU ratio "
                    f"{run['replay_cpu_ratio']:.0%})"
                    if replay
                    else ""
                ),
                file=sys.stderr,
                flush=True,
            )

    def median(runs: list[dict[str, float]], key: str) -> float:
        return statistics.median(r[key] for r in runs)

    waves = [
        {
            "engine": label.split("/")[0],
            "backend": label.split("/")[1],
            "wave_size": label.split("/")[2],
            "eval_env_steps_per_second": round(median(runs, "eval")),
            "raw_mujoco_steps_per_second": round(median(runs, "raw")),
            "ratio": round(median(runs, "ratio"), 3),
            "eval_cpu_us_per_step": round(median(runs, "eval_cpu_us"), 1),
            "raw_cpu_us_per_step": round(median(runs, "raw_cpu_us"), 1),
            "cpu_ratio": round(median(runs, "cpu_ratio"), 3),
            **(
                {
                    "replay_steps_per_second": round(median(runs, "replay")),
                    "replay_ratio": round(median(runs, "replay_ratio"), 3),
                    "replay_cpu_us_per_step": round(median(runs, "replay_cpu_us"), 1),
                    "replay_cpu_ratio": round(median(runs, "replay_cpu_ratio"), 3),
                }
                if replay
                else {}
            ),
        }
        for label, runs in measured.items()
    ]
    chosen = default_backend(get_scenario(args.scenario))
    default = next(
        (
            w
            for w in waves
            if w["wave_size"] == str(DEFAULT_WAVE_SIZE)
            and w["backend"] == chosen
            and w["engine"] == engines[0]
        ),
        None,
    )
    commit = subprocess.run(
        ["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True
    ).stdout.strip()
    print(
        json.dumps(
            {
                "benchmark": "eval_throughput",
                "scenario": args.scenario,
                "grid_points": len(result.omegas),
                "episodes": args.episodes,
                "workers": workers,
                "rounds": args.rounds,
                "waves": waves,
                "best": max(waves, key=lambda w: w["ratio"]),
                "default_wave_size": DEFAULT_WAVE_SIZE,
                "default_backend": chosen,
                "default_engine": engines[0],
                "ratio_at_default": default["ratio"] if default else None,
                "cpu_ratio_at_default": default["cpu_ratio"] if default else None,
                "replay_ratio_at_default": default.get("replay_ratio") if default else None,
                "replay_cpu_ratio_at_default": (
                    default.get("replay_cpu_ratio") if default else None
                ),
                "policy_block": POLICY_BLOCK,
                "identical_returns_across_backends_and_waves": True,
                "load_average_before": [round(x, 2) for x in load_before],
                "load_average_after": [round(x, 2) for x in os.getloadavg()],
                "cores": default_workers(),
                "commit": commit,
                "machine": platform.machine(),
            }
        )
    )


if __name__ == "__main__":
    main()
