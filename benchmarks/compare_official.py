"""Opt-in comparison (not in CI): the authors' M2TD3 agent against ours with ``official-code``.

    python benchmarks/compare_official.py --official-dir /tmp/official-M2TD3 \\
        --scenario HalfCheetah-1 --steps 100000 --start-steps 10000 --seeds 0,1,2 \\
        --out runs/compare_official

``--official-dir`` is a checkout of akimotolab/M2TD3 that the user fetched separately (it is never
copied into this repository). It needs PyTorch: ``pip install -e '.[official]'``. Only the agent
class is imported from it (``M2TD3/m2td3.py`` or ``SOFT_M2TD3/soft_m2td3.py`` with their
``utils/``); their ``trainer.py`` (which imports their vendored old gym, mujoco-py and hydra) is
not. Its loop is re-stated here, on OUR scenario environment
(``gymnasium.make("m2td3/<name>-v0")``):

- uniform actions and ω from their ``rand_state`` while ``step <= start_steps``, then
  ``agent.get_action(s)`` and, at each episode start, ``agent.get_omega()`` (trainer.py 115-144,
  164-171); ω is clipped to Ω;
- ``set_current_episode_len`` with the length of the previous episode (1000 before the first),
  ``add_memory`` of the action as the agent returned it (unclipped), ``agent.train(step)`` when
  ``step >= start_steps``, ``done = terminated or truncated`` (old gym's TimeLimit), steps counted
  from 0 and the run ending after the step ``step == max_steps`` (trainer.py 160-219);
- their seeding: ``torch.manual_seed(seed)`` and ``np.random.RandomState(seed)`` before the agent
  is built, and every episode reset with the run seed (``env.seed(seed)`` on a fresh env per
  episode, trainer.py 208-217), so every training episode starts from the same initial state;
- their checkpoints: the policy at every ``evaluate_interval`` step and at the last step, here as
  ``.npz`` of the ``state_dict`` arrays (no pickle); the final one is what is evaluated.

The shim (environment-specific adaptation, nothing else): the environment is ours, not their
XML-rewriting ``make_env``; ω is set by ``reset(options={"omega": ω})``; the env receives the action
clipped to A (``--official-env-action unclipped`` sends it as drawn, as their old gym did, where the
simulator clamps the control but the control cost sees the unclipped action); the device is the
CPU. Their config values are read from the checkout's ``configs/*.yaml`` (``default.yaml``, the
algorithm's and the scenario's environment file, whose Ω must equal ours), with ``start_steps``,
``max_steps`` and the seed overridden. Diagnostic switches (defaults are their code as it is):
``--official-action-noise per-dimension`` draws the behaviour noise independently per action
dimension instead of their one scalar for all dimensions; ``--reset-seed per-episode`` resets every
episode with a seed of its own (``run_seed · 100003 + episode``), in their loop and in ours
(``--set reset_seed=per_episode``): the D9 hypothesis of issue 21.

Ours is trained with ``m2td3 train --preset official-code --set start_steps=T --seeds ...`` (the
same seeds, budget and T_rand; the seeds in one process, one thread). Both final policies are then
evaluated on our grid (``m2td3.evaluation.grid.evaluate_policy``: 10 points per dimension × 30
episodes, the same evaluation seed). Writes ``OUT/<agent>/s<seed>/evaluation.{npz,json}`` and
``OUT/table.md``; prints the table (R_worst / R_average / R_ref, avg ± s.e. and per seed) and, last,
one JSON line.

Three agents: ``official`` (theirs), ``ours`` (``official-code``) and ``ours-paper`` (``paper``).
What is reused is keyed: every result lies in ``OUT/<agent>/<settings>/<commit>/s<seed>/`` where
``<settings>`` hashes the training and evaluation settings and ``<commit>`` is the code's commit (of
this repository, and of ``--official-dir`` for theirs; ``+dirty`` when ``src/`` or this script has
uncommitted changes). A rerun reuses only results of the same settings and commit; a result found
at another commit is named and recomputed. ``--table-only`` assembles the table from the newest
result of each seed whatever its commit, and lists the commits. ``--eval-seeds 0,1,2`` re-grades
every final policy with more evaluation seeds (the first is the table's); the spread of R_worst
across them is the grading noise.

``--updates N`` is another mode (issue 21, part 1): no training, no evaluation; both agents built
on the same weights and candidates get the same N mini-batches, and every update is compared to
float32 drift (what, and the tolerance: ``benchmarks/official_updates.py``; docs/algorithms.md,
"Update-level equivalence with the authors' code"). With ``--algorithm``, ``--scenario``, the
first of ``--seeds``, ``--start-steps`` (the first step number), ``--target-noise fed|zero``,
``--episode-every``, ``--lengths episodes|cycle``, ``--ties 8,20``, ``--critic-bias`` and
``--ours-set name=value`` (a deliberate difference, to see it fail). Writes
``OUT/updates/*.md`` and ``*.json``, prints the table and, last, one JSON line; exit status 1 when
a difference exceeds float32 drift::

    python benchmarks/compare_official.py --official-dir /tmp/official-M2TD3 \\
        --scenario HalfCheetah-1 --updates 40 --algorithm soft-m2td3 --out runs/compare_official
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

THREADS_ENV = {
    "OMP_NUM_THREADS": "1",
    "MKL_NUM_THREADS": "1",
    "XLA_FLAGS": "--xla_cpu_multi_thread_eigen=false intra_op_parallelism_threads=1",
}
os.environ.update(THREADS_ENV)

import gymnasium as gym  # noqa: E402

import m2td3  # noqa: E402,F401  (registers the m2td3/<scenario>-v0 ids)
from m2td3.evaluation.grid import evaluate_policy  # noqa: E402
from m2td3.run_folder.grid import GridEvaluation  # noqa: E402
from m2td3.scenarios import get_scenario  # noqa: E402

if __package__:  # imported as benchmarks.compare_official (the tests)
    from benchmarks import official_agent
else:  # run as a script: its folder is first on sys.path
    import official_agent
OFFICIAL_ALGORITHMS = official_agent.OFFICIAL_ALGORITHMS
import_official = official_agent.import_official
load_official_policy = official_agent.load_official_policy
official_config = official_agent.official_config
save_official_policy = official_agent.save_official_policy


def train_official(args: argparse.Namespace, seed: int, folder: Path) -> Path:
    """Their trainer's loop (trainer.py ``Trainer.main`` / ``interact``) on our environment."""
    import torch

    torch.set_num_threads(1)
    config = official_config(
        args.official_dir, args.scenario, args.algorithm, args.steps, args.start_steps, seed
    )
    agent_class = import_official(args.official_dir, args.algorithm)
    env = gym.make(get_scenario(args.scenario).gym_id)
    low, high = env.action_space.low, env.action_space.high
    omega_low = np.array(config["environment"]["change_param_min"], np.float64)
    omega_high = np.array(config["environment"]["change_param_max"], np.float64)
    start_steps = config["algorithm"]["start_steps"]
    max_steps = config["algorithm"]["max_steps"]
    interval = int(config["evaluation"]["evaluate_interval"])
    max_episode_steps = env.spec.max_episode_steps

    torch.manual_seed(seed)  # trainer.py 37-38
    rand_state = np.random.RandomState(seed)
    obs_dim, action_dim = env.observation_space.shape[0], env.action_space.shape[0]
    agent = agent_class(
        config, obs_dim, action_dim, len(omega_low), float(high[0]), rand_state, torch.device("cpu")
    )

    def behaviour_action(obs: np.ndarray) -> np.ndarray:
        if args.official_action_noise == "shared":  # their get_action: one scalar for all dims
            return agent.get_action(obs)
        mean = agent.get_action(obs, greedy=True)
        return (mean + rand_state.normal(0.0, agent.policy_std, size=mean.shape)).astype(np.float32)

    step, episode_len, episode, returns = 0, max_episode_steps, 0, []
    started = time.perf_counter()
    finished = False
    while not finished:
        agent.set_current_episode_len(episode_len)  # trainer.py 205-207
        episode_len = 0
        if step <= start_steps:
            omega = rand_state.uniform(omega_low, omega_high, size=len(omega_low))
        else:
            omega = agent.get_omega()[0]
        omega = np.clip(omega, omega_low, omega_high)
        reset_seed = seed if args.reset_seed == "as-code" else seed * 100_003 + episode
        obs, _ = env.reset(seed=int(reset_seed), options={"omega": omega})
        total = 0.0
        for _ in range(max_episode_steps):  # trainer.py interact()
            if step <= start_steps:
                action = rand_state.uniform(low, high, size=low.shape).astype(low.dtype)
            else:
                action = behaviour_action(obs)
            sent = np.clip(action, low, high) if args.official_env_action == "clipped" else action
            next_obs, reward, terminated, truncated, _ = env.step(sent)
            done = terminated or truncated
            agent.add_memory(obs, action, next_obs, reward, done, omega)
            if step >= start_steps:
                agent.train(step)
            obs = next_obs
            total += float(reward)
            if step % interval == 0 or step >= max_steps:
                save_official_policy(agent, folder / "policies" / f"policy-{step}.npz")
            if step >= max_steps:
                finished = True
                break
            step += 1
            episode_len += 1  # noqa: SIM113 (counted as trainer.py counts it)
            if done:
                break
        episode += 1
        if not finished:
            returns.append(total)
        if args.verbose and episode % 20 == 0:
            rate = step / (time.perf_counter() - started)
            print(f"  official s{seed}: step {step}, return {total:.1f}, {rate:.0f} steps/s")
    env.close()
    (folder / "train.json").write_text(
        json.dumps(
            {
                "steps": step,
                "episodes": episode,
                "wall_seconds": time.perf_counter() - started,
                "episode_returns": returns,
            }
        )
    )
    return folder / "policies" / f"policy-{step}.npz"


#: Our agents: the preset each trains with.
OUR_PRESETS = {"ours": "official-code", "ours-paper": "paper"}
AGENTS = ("official", *OUR_PRESETS)
METRICS = ("worst", "average", "reference")


def train_ours(args: argparse.Namespace, agent: str, seeds: list[int], root: Path) -> None:
    """``m2td3 train --preset <agent's preset>`` for all seeds, in one process."""
    command = [
        sys.executable,
        "-m",
        "m2td3.cli",
        "train",
        "--scenario",
        args.scenario,
        "--algorithm",
        args.algorithm,
        "--preset",
        OUR_PRESETS[agent],
        "--steps",
        str(args.steps),
        "--set",
        f"start_steps={args.start_steps}",
        "--seeds",
        ",".join(map(str, seeds)),
        "--run-dir",
        str(root),
        "--no-progress",
    ]
    if agent == "ours" and args.reset_seed == "per-episode":
        command += ["--set", "reset_seed=per_episode"]
    print("  " + " ".join(command[2:]), flush=True)
    subprocess.run(command, check=True, env={**os.environ, **THREADS_ENV})


def load_ours(run_dir: Path):
    try:  # the module moved between releases of this repository
        from m2td3.run_folder.policy import load_policy
    except ImportError:
        from m2td3.run_folder import load_policy
    return load_policy(run_dir, "last")


def code_commit(repository: Path, watched: tuple[str, ...] = ()) -> str:
    """The checkout's commit (12 digits), ``+dirty`` when ``watched`` paths have changes."""
    try:
        head = subprocess.run(
            ["git", "-C", str(repository), "rev-parse", "HEAD"],
            capture_output=True,
            text=True,
            check=True,
        ).stdout.strip()[:12]
        changes = subprocess.run(
            ["git", "-C", str(repository), "status", "--porcelain", "--", *watched],
            capture_output=True,
            text=True,
            check=True,
        ).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return "unknown"
    return head + ("+dirty" if changes else "")


def settings_key(args: argparse.Namespace, agent: str) -> dict[str, Any]:
    """What a result of ``agent`` depends on, besides the code and the training seed."""
    key = {
        "agent": agent,
        "scenario": args.scenario,
        "algorithm": args.algorithm,
        "steps": args.steps,
        "start_steps": args.start_steps,
        "reset_seed": "as-code" if agent == "ours-paper" else args.reset_seed,
        "points_per_dim": args.points,
        "episodes": args.episodes,
    }
    if agent == "official":
        key |= {
            "official_action_noise": args.official_action_noise,
            "official_env_action": args.official_env_action,
        }
    else:
        key["preset"] = OUR_PRESETS[agent]
    return key


def short_hash(value: Any) -> str:
    import hashlib

    return hashlib.sha256(json.dumps(value, sort_keys=True).encode()).hexdigest()[:10]


def evaluate(
    args: argparse.Namespace, act, path: Path, meta: dict[str, Any], eval_seed: int
) -> GridEvaluation:
    result = evaluate_policy(
        act,
        args.scenario,
        points_per_dim=args.points,
        episodes=args.episodes,
        seed=eval_seed,
        workers=args.workers,
    )
    result.meta.update(meta)
    result.save(path)
    return result


def mean_se(values: list[float]) -> tuple[float, float | None]:
    """Mean and standard error over seeds (None for a single seed)."""
    v = np.asarray(values, float)
    se = float(v.std(ddof=1) / np.sqrt(len(v))) if len(v) > 1 else None
    return float(v.mean()), se


def paired_tests(a: dict[int, float], b: dict[int, float]) -> dict[str, Any]:
    """Sign test over the seeds both have (two-sided binomial, ties dropped), Welch's t-test
    over all seeds of each, and Pearson's r over the seeds both have: how far a seed's value in
    one predicts it in the other (the seed-by-seed agreement a shared start state would give)."""
    from scipy import stats

    common = sorted(set(a) & set(b))
    diffs = [a[s] - b[s] for s in common]
    wins, losses = sum(d > 0 for d in diffs), sum(d < 0 for d in diffs)
    sign_p = (
        float(stats.binomtest(wins, wins + losses, 0.5).pvalue) if wins + losses else float("nan")
    )
    welch_p = float("nan")
    if len(a) > 1 and len(b) > 1:
        welch_p = float(stats.ttest_ind(list(a.values()), list(b.values()), equal_var=False).pvalue)
    pearson_r = float("nan")
    if len(common) > 2 and np.std([a[s] for s in common]) and np.std([b[s] for s in common]):
        pearson_r = float(np.corrcoef([a[s] for s in common], [b[s] for s in common])[0, 1])
    return {
        "pearson_r": pearson_r,
        "paired_seeds": common,
        "a_higher": wins,
        "b_higher": losses,
        "sign_p": sign_p,
        "welch_p": welch_p,
    }


def table(rows: dict[str, dict[int, dict[str, Any]]], commits: dict[str, set[str]]) -> str:
    lines = [
        "| agent | seeds | R_worst | R_average | R_ref | commit |",
        "|---|---|---|---|---|---|",
    ]
    for agent, by_seed in rows.items():
        seeds = sorted(by_seed)
        cells = []
        for metric in METRICS:
            m, se = mean_se([by_seed[s][metric] for s in seeds])
            cells.append(f"{m:.1f}" if se is None else f"{m:.1f} ± {se:.1f}")
        lines.append(
            f"| {agent} | {len(seeds)} | "
            + " | ".join(cells)
            + f" | {', '.join(sorted(commits[agent]))} |"
        )
    lines += [
        "",
        "| agent | seed | R_worst | R_average | R_ref | worst ω |",
        "|---|---|---|---|---|---|",
    ]
    for agent, by_seed in rows.items():
        for s in sorted(by_seed):
            r = by_seed[s]
            omega = ", ".join(f"{w:.2f}" for w in r["worst_omega"])
            lines.append(
                f"| {agent} | {s} | {r['worst']:.1f} | {r['average']:.1f} | {r['reference']:.1f}"
                f" | {omega} |"
            )
    agents = list(rows)
    if len(agents) > 1:
        lines += [
            "",
            "| a vs b | metric | paired seeds | a higher | b higher | sign test p | Welch p "
            "| Pearson r |",
            "|---|---|---|---|---|---|---|---|",
        ]
        for i, a in enumerate(agents):
            for b in agents[i + 1 :]:
                for metric in METRICS:
                    t = paired_tests(
                        {s: r[metric] for s, r in rows[a].items()},
                        {s: r[metric] for s, r in rows[b].items()},
                    )
                    lines.append(
                        f"| {a} vs {b} | {metric} | {len(t['paired_seeds'])} | {t['a_higher']} |"
                        f" {t['b_higher']} | {t['sign_p']:.3f} | {t['welch_p']:.3f} |"
                        f" {t['pearson_r']:.2f} |"
                    )
    return "\n".join(lines)


def regrade_table(regrades: dict[str, dict[int, dict[int, float]]]) -> str:
    """R_worst of each final policy under each evaluation seed: the grading noise."""
    lines = [
        "| agent | seed | R_worst per evaluation seed | spread (max − min) |",
        "|---|---|---|---|",
    ]
    for agent, by_seed in regrades.items():
        for s, by_eval in sorted(by_seed.items()):
            values = [by_eval[e] for e in sorted(by_eval)]
            cells = ", ".join(f"{e}: {by_eval[e]:.1f}" for e in sorted(by_eval))
            lines.append(f"| {agent} | {s} | {cells} | {max(values) - min(values):.1f} |")
    return "\n".join(lines) + "\n\n" + regrade_summary(regrades)


def regrade_summary(regrades: dict[str, dict[int, dict[int, float]]]) -> str:
    """Does the comparison survive another evaluation seed? Per evaluation seed, each agent's
    R_worst over the seeds graded with every evaluation seed, and each pair's paired sign test;
    then the median spread of one policy's R_worst (the evaluation's own noise)."""
    eval_seeds = sorted({e for by_seed in regrades.values() for v in by_seed.values() for e in v})
    full = {
        agent: {s: v for s, v in by_seed.items() if set(v) == set(eval_seeds)}
        for agent, by_seed in regrades.items()
    }
    full = {agent: by_seed for agent, by_seed in full.items() if by_seed}
    agents = list(full)
    pairs = [(a, b) for i, a in enumerate(agents) for b in agents[i + 1 :]]
    header = "| evaluation seed | " + " | ".join(f"{a} R_worst (seeds)" for a in agents)
    header += "".join(f" | {a} vs {b}: a higher, b higher, sign p" for a, b in pairs) + " |"
    lines = [header, "|" + "---|" * (1 + len(agents) + len(pairs))]
    for e in eval_seeds:
        cells = []
        for agent in agents:
            m, se = mean_se([v[e] for v in full[agent].values()])
            cells.append(
                f"{m:.1f}" + ("" if se is None else f" ± {se:.1f}") + f" ({len(full[agent])})"
            )
        for a, b in pairs:
            t = paired_tests(
                {s: v[e] for s, v in full[a].items()}, {s: v[e] for s, v in full[b].items()}
            )
            cells.append(f"{t['a_higher']}, {t['b_higher']}, {t['sign_p']:.3f}")
        lines.append(f"| {e} | " + " | ".join(cells) + " |")
    spreads = [
        max(v.values()) - min(v.values()) for by_seed in full.values() for v in by_seed.values()
    ]
    lines += [
        "",
        f"Spread of one policy's R_worst over evaluation seeds {eval_seeds}: median "
        f"{np.median(spreads):.1f}, range {min(spreads):.1f}-{max(spreads):.1f} "
        f"({len(spreads)} policies).",
    ]
    return "\n".join(lines)


def parse_seeds(text: str) -> list[int]:
    if "-" in text:
        first, last = (int(v) for v in text.split("-"))
        return list(range(first, last + 1))
    return [int(v) for v in text.split(",") if v]


def result_folder(args: argparse.Namespace, agent: str, commit: str, seed: int) -> Path:
    return args.out / agent / short_hash(settings_key(args, agent)) / commit / f"s{seed}"


def newest_result(args: argparse.Namespace, agent: str, seed: int, eval_seed: int) -> Path | None:
    """The newest evaluation of ``seed`` under these settings at any commit (``--table-only``)."""
    root = args.out / agent / short_hash(settings_key(args, agent))
    found = sorted(
        root.glob(f"*/s{seed}/evaluation_e{eval_seed}.json"), key=lambda p: p.stat().st_mtime
    )
    return found[-1].with_suffix("") if found else None


def run_agent(
    args: argparse.Namespace, agent: str, seed: int, commit: str, dims: tuple[int, int, float]
) -> None:
    """Train (unless the final policy of this key exists) and evaluate at every eval seed."""
    folder = result_folder(args, agent, commit, seed)
    key = {**settings_key(args, agent), "commit": commit, "train_seed": seed}
    todo = [e for e in args.eval_seeds if not (folder / f"evaluation_e{e}.json").exists()]
    if not todo:
        return
    older = [
        p.parent.parent.name
        for p in (args.out / agent / short_hash(settings_key(args, agent))).glob(f"*/s{seed}")
        if p.parent.name != commit
    ]
    if older:
        print(
            f"{agent}, seed {seed}: results at commit(s) {', '.join(older)} are not this "
            f"commit ({commit}): recomputing (--table-only would use them)",
            flush=True,
        )
    folder.mkdir(parents=True, exist_ok=True)
    if agent == "official":
        final = folder / "policies" / f"policy-{args.steps}.npz"
        if not final.exists():
            print(f"official agent, seed {seed}: training", flush=True)
            final = train_official(args, seed, folder)
        network = official_config(
            args.official_dir, args.scenario, args.algorithm, args.steps, args.start_steps, seed
        )["network"]
        act = load_official_policy(args.official_dir, final, dims, network)
        what = final.name
    else:
        run_dir = folder / "runs" / f"{get_scenario(args.scenario).name}__{args.algorithm}__s{seed}"
        if (run_dir / "config.json").exists() and not (run_dir / "summary.json").exists():
            print(f"{agent} ({OUR_PRESETS[agent]}), seed {seed}: resuming {run_dir}", flush=True)
            command = [sys.executable, "-m", "m2td3.cli", "train", "--resume", str(run_dir)]
            subprocess.run(
                [*command, "--no-progress"], check=True, env={**os.environ, **THREADS_ENV}
            )  # an interrupted run continues where its last state left it
        elif not (run_dir / "summary.json").exists():
            print(f"{agent} ({OUR_PRESETS[agent]}), seed {seed}: training", flush=True)
            train_ours(args, agent, [seed], folder / "runs")
        act = load_ours(run_dir)
        what = f"step {act.step}"
    for eval_seed in todo:
        print(
            f"{agent}, seed {seed}: evaluating {what} with evaluation seed {eval_seed}", flush=True
        )
        evaluate(
            args,
            act,
            folder / f"evaluation_e{eval_seed}",
            {**key, "eval_seed": eval_seed},
            eval_seed,
        )


def update_equivalence(args: argparse.Namespace) -> dict[str, Any]:
    """``--updates N``: both agents, the same N mini-batches, max |Δ| per update (see
    benchmarks/official_updates.py for what is compared and the float32-drift tolerance).
    Prints the table and, last, one JSON line; exits with status 1 beyond the tolerance."""
    import official_updates

    from m2td3.algorithms.base import Hyperparameters

    seed = parse_seeds(args.seeds)[0]
    overrides = dict(Hyperparameters.parse(text) for text in args.ours_set)
    result = official_updates.check_updates(
        args.official_dir,
        args.scenario,
        args.algorithm,
        args.updates,
        seed=seed,
        start_steps=args.start_steps,
        steps=args.steps,
        episode_every=args.episode_every,
        noise=args.target_noise,
        ours_overrides=overrides,
        lengths=args.lengths,
        ties=tuple(int(t) for t in args.ties.split(",") if t),
        critic_bias=args.critic_bias,
    )
    text = official_updates.table(result)
    folder = args.out / "updates"
    folder.mkdir(parents=True, exist_ok=True)
    name = f"{args.algorithm}_{args.scenario}_n{args.updates}_s{seed}_{args.target_noise}"
    schedule = [args.episode_every, args.lengths, args.ties, args.critic_bias]
    if overrides or schedule != [10, "episodes", "", 0.0]:
        name += "_" + short_hash([overrides, schedule])
    (folder / f"{name}.md").write_text(text + "\n")
    (folder / f"{name}.json").write_text(json.dumps(result, indent=1, default=float))
    print(text)
    summary = {k: v for k, v in result.items() if k not in ("rows", "refreshes", "cases")}
    print(json.dumps(summary, default=float))
    if not result["ok"]:
        raise SystemExit(1)
    return result


def main(argv: list[str] | None = None) -> dict[str, Any]:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--official-dir", type=Path, required=True)
    parser.add_argument("--scenario", default="HalfCheetah-1")
    parser.add_argument("--algorithm", default="m2td3", choices=sorted(OFFICIAL_ALGORITHMS))
    parser.add_argument("--steps", type=int, default=100_000)
    parser.add_argument("--start-steps", type=int, default=10_000)
    parser.add_argument("--seeds", default="0,1,2")
    parser.add_argument("--agents", default="official,ours", help=f"a comma list of {AGENTS}")
    parser.add_argument("--points", type=int, default=10, help="grid points per dimension")
    parser.add_argument("--episodes", type=int, default=30, help="episodes per grid point")
    parser.add_argument("--eval-seeds", default="0", help="evaluation seeds; the first is tabled")
    parser.add_argument("--workers", type=int, default=1, help="evaluation processes")
    parser.add_argument("--out", type=Path, default=Path("runs/compare_official"))
    parser.add_argument(
        "--table-only",
        action="store_true",
        help="assemble the table from existing results at any commit",
    )
    parser.add_argument(
        "--official-action-noise", choices=("shared", "per-dimension"), default="shared"
    )
    parser.add_argument(
        "--reset-seed",
        choices=("as-code", "per-episode"),
        default="as-code",
        help="per-episode: every training episode of official and ours reset "
        "with a seed of its own (D9 off)",
    )
    parser.add_argument(
        "--official-env-action", choices=("clipped", "unclipped"), default="clipped"
    )
    parser.add_argument("--verbose", action="store_true")
    parser.add_argument(
        "--updates",
        type=int,
        default=0,
        help="update-level equivalence instead of the study: N identical mini-batches "
        "(benchmarks/official_updates.py)",
    )
    parser.add_argument(
        "--target-noise",
        choices=("fed", "zero"),
        default="fed",
        help="--updates: target-policy noise fed identically to both, or zero in both",
    )
    parser.add_argument(
        "--episode-every",
        type=int,
        default=10,
        help="--updates: an episode start (candidate refresh) every this many updates",
    )
    parser.add_argument(
        "--lengths",
        choices=("episodes", "cycle"),
        default="episodes",
        help="--updates: T_last per episode (EPISODE_LENGTHS) or per update (issue 21's LENGTHS)",
    )
    parser.add_argument(
        "--ties",
        default="",
        help="--updates: a comma list of updates before which two candidates are made identical "
        "(e.g. 8,20: official_updates.TIES)",
    )
    parser.add_argument(
        "--critic-bias",
        type=float,
        default=0.0,
        help="--updates: their network.p_bias (both critics' output bias), for both",
    )
    parser.add_argument(
        "--ours-set",
        action="append",
        default=[],
        metavar="NAME=VALUE",
        help="--updates: change one of our hyperparameters after building (to see the check "
        "fail on a real difference)",
    )
    args = parser.parse_args(argv)
    args.scenario = get_scenario(args.scenario).name
    if not (args.official_dir / "configs").is_dir():
        raise SystemExit(f"--official-dir {args.official_dir}: no configs/ (a checkout of M2TD3?)")
    if args.updates:
        return update_equivalence(args)
    agents = [a for a in args.agents.split(",") if a]
    if not agents or any(a not in AGENTS for a in agents):
        raise SystemExit(f"--agents: a comma list of {', '.join(AGENTS)}, got {args.agents!r}")
    seeds = parse_seeds(args.seeds)
    args.eval_seeds = parse_seeds(args.eval_seeds)
    ours_commit = code_commit(
        Path(__file__).parent.parent, ("src", "benchmarks/compare_official.py")
    )
    commits = {
        "official": f"{code_commit(args.official_dir)}/{ours_commit}",
        **{agent: ours_commit for agent in OUR_PRESETS},
    }
    probe = gym.make(get_scenario(args.scenario).gym_id)
    dims = (
        probe.observation_space.shape[0],
        probe.action_space.shape[0],
        float(probe.action_space.high[0]),
    )
    probe.close()

    rows: dict[str, dict[int, dict[str, Any]]] = {}
    regrades: dict[str, dict[int, dict[int, float]]] = {}
    used_commits: dict[str, set[str]] = {}
    for agent in agents:
        rows[agent], regrades[agent], used_commits[agent] = {}, {}, set()
        for seed in seeds:
            if not args.table_only:
                run_agent(args, agent, seed, commits[agent].replace("/", "_"), dims)
            for eval_seed in args.eval_seeds:
                path = newest_result(args, agent, seed, eval_seed)
                if path is None:
                    continue
                result = GridEvaluation.load(path)
                regrades[agent].setdefault(seed, {})[eval_seed] = result.worst
                if eval_seed == args.eval_seeds[0]:
                    rows[agent][seed] = result.summary()
                    used_commits[agent].add(str(result.meta.get("commit", "?")))
        if not rows[agent]:
            print(f"{agent}: no result for seeds {seeds} under these settings")
            del rows[agent]
    text = table(rows, used_commits)
    if len(args.eval_seeds) > 1:
        text += "\n\nGrading noise (R_worst of the same policy, other evaluation seeds):\n\n"
        text += regrade_table(regrades)
    header = (
        f"{args.algorithm} on {args.scenario}, {args.steps:,} steps, T_rand {args.start_steps:,}, "
        f"seeds {seeds}; grid {args.points}/dim × {args.episodes} episodes, eval seed "
        f"{args.eval_seeds[0]}; reset seed {args.reset_seed}; official shim: noise "
        f"{args.official_action_noise}, env action {args.official_env_action}"
    )
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / f"table_{short_hash([header, agents])}.md").write_text(
        header + "\n\n" + text + "\n"
    )
    print(header)
    print(text)
    result = {
        "scenario": args.scenario,
        "steps": args.steps,
        "start_steps": args.start_steps,
        "reset_seed": args.reset_seed,
        "points_per_dim": args.points,
        "episodes": args.episodes,
        "eval_seeds": args.eval_seeds,
        "agents": {
            agent: {
                metric: {
                    "mean": mean_se([r[metric] for r in by_seed.values()])[0],
                    "se": mean_se([r[metric] for r in by_seed.values()])[1],
                    "per_seed": {s: r[metric] for s, r in by_seed.items()},
                }
                for metric in METRICS
            }
            | {
                "worst_omega": {s: r["worst_omega"] for s, r in by_seed.items()},
                "commits": sorted(used_commits[agent]),
            }
            for agent, by_seed in rows.items()
        },
    }
    print(json.dumps(result))
    return result


if __name__ == "__main__":
    main()
