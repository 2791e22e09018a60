"""Opt-in learning study (not in CI): variants × seeds on one scenario at a reduced budget.

    python benchmarks/learning_check.py --scenario InvertedPendulum-1 --steps 100000 \\
        --start-steps 10000 --seeds 0-4 --variant td3 --variant dr --variant m2td3 \\
        --variant m2td3:paper:omega_input=normalized --parallel 2 --out runs/study_ip

A variant is ``ALGORITHM[:PRESET][:NAME=VALUE,...]`` (preset default ``paper``; the overrides are
``--set`` assignments). Each variant trains all its seeds in **one process** (``m2td3 train
--seeds``: K environments in lockstep, one vmapped update), ``--parallel`` variants at a time, one
thread each. Then the last checkpoint of every seed is evaluated on the full grid (10 points per
dimension × 30 episodes). Finished seeds are skipped and interrupted ones resumed one by one.
``--table-only`` reads runs trained and evaluated before (e.g. variants run by separate commands
into one ``--out``) and only writes the table.

Learning curves of the worst case (``--curve-episodes E``): every checkpoint
(``--checkpoint-interval``) is graded on the ``--curve-points`` grid × E episodes instead of the
last one on the full grid; ``OUT/curves.md`` gets R_worst and R_average per step (mean ± s.e. over
seeds) and ``m2td3 report`` draws them (``OUT/report/``). ``--per-seed`` trains each seed as its
own ``m2td3 train --seed`` process (``--parallel`` seeds at a time, variants interleaved seed by
seed) so that the first seeds of every variant finish first:

    python benchmarks/learning_check.py --scenario HalfCheetah-1 --steps 100000 \\
        --start-steps 10000 --seeds 0-4 --checkpoint-interval 10000 --curve-episodes 10 \\
        --per-seed --out runs/curves_hc

Writes ``OUT/table.md`` and ``OUT/results.json``: per variant R_worst, R_average, R_ref (avg ± s.e.
and per seed), each seed's worst ω, the first training step at which an episode return reached
``--target-return`` (if given), and the training-return learning curves (``OUT/curves.png``).
The last printed line is JSON.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path

import numpy as np

ENV = {
    **os.environ,
    "OMP_NUM_THREADS": "1",
    "XLA_FLAGS": "--xla_cpu_multi_thread_eigen=false intra_op_parallelism_threads=1",
}
CLI = [sys.executable, "-m", "m2td3.cli"]


@dataclass(frozen=True)
class Variant:
    algorithm: str
    preset: str
    overrides: tuple[str, ...]

    @classmethod
    def parse(cls, text: str) -> Variant:
        fields = text.split(":")
        if not 1 <= len(fields) <= 3 or not fields[0]:
            raise SystemExit(f"--variant expects ALGORITHM[:PRESET][:NAME=VALUE,...], got {text!r}")
        preset = fields[1] if len(fields) > 1 and fields[1] else "paper"
        overrides = tuple(o for o in fields[2].split(",") if o) if len(fields) > 2 else ()
        return cls(fields[0], preset, overrides)

    @property
    def label(self) -> str:
        label = self.algorithm if self.preset == "paper" else f"{self.algorithm} ({self.preset})"
        return label + (f" [{', '.join(self.overrides)}]" if self.overrides else "")

    @property
    def folder(self) -> str:
        name = "__".join([self.algorithm, self.preset, *self.overrides])
        return name.replace("=", "-").replace(",", "_")


def parse_seeds(text: str) -> list[int]:
    if "-" in text:
        first, last = (int(v) for v in text.split("-"))
        return list(range(first, last + 1))
    return [int(v) for v in text.split(",")]


def seed_dir(out: Path, scenario: str, variant: Variant, seed: int) -> Path:
    return out / variant.folder / f"{scenario}__{variant.algorithm}__s{seed}"


def evaluate_command(args: argparse.Namespace, run: Path) -> list[str]:
    """The last checkpoint on the full grid, or with ``--curve-episodes`` every checkpoint."""
    curve = (
        ["--checkpoints", "all", "--points", str(args.curve_points), "--episodes",
         str(args.curve_episodes)]
        if args.curve_episodes
        else []
    )  # fmt: skip
    return [*CLI, "evaluate", str(run), *curve, "--workers", "1", "--no-progress"]


def train_options(args: argparse.Namespace, variant: Variant) -> list[str]:
    sets = [f"start_steps={args.start_steps}", *variant.overrides]
    return [
        "--scenario", args.scenario, "--algorithm", variant.algorithm, "--preset", variant.preset,
        "--steps", str(args.steps), "--checkpoint-interval",
        str(args.checkpoint_interval or args.steps // 4),
        *[item for assignment in sets for item in ("--set", assignment)], "--no-progress",
    ]  # fmt: skip


def finish_and_evaluate(args: argparse.Namespace, run: Path) -> None:
    """Resume the run if it was interrupted, then evaluate it."""
    if not (run / "summary.json").exists():
        subprocess.run([*CLI, "train", "--resume", str(run), "--no-progress"], check=True, env=ENV)
    subprocess.run(evaluate_command(args, run), check=True, env=ENV)


def check_evaluated(run: Path) -> None:
    if not (run / "evaluation" / "summary.json").exists():
        raise SystemExit(f"--table-only: {run} has no evaluation/summary.json")


def train_one_seed(args: argparse.Namespace, variant: Variant, seed: int) -> Path:
    """``--per-seed``: one seed in its own process, resumed if interrupted, then evaluated."""
    run = seed_dir(args.out, args.scenario, variant, seed)
    if args.table_only:
        check_evaluated(run)
        return run
    if not (run / "config.json").exists():
        command = [*CLI, "train", *train_options(args, variant), "--seed", str(seed)]
        subprocess.run([*command, "--run-dir", str(run)], check=True, env=ENV)
    finish_and_evaluate(args, run)
    return run


def train_variant(args: argparse.Namespace, variant: Variant, seeds: list[int]) -> list[Path]:
    """All seeds of a variant in one process; any interrupted seed resumed on its own."""
    runs = [seed_dir(args.out, args.scenario, variant, s) for s in seeds]
    if args.table_only:  # runs trained and evaluated before (by any commit): read them only
        for run in runs:
            check_evaluated(run)
        return runs
    if args.at_step is not None:  # no training: evaluate the runs' checkpoint at that step
        for run in runs:
            subprocess.run(
                [*CLI, "evaluate", str(run), "--checkpoints", str(args.at_step), "--workers", "1",
                 "--no-progress"],
                check=True, env=ENV,
            )  # fmt: skip
        return runs
    if not any((run / "config.json").exists() for run in runs):
        seed_list = ",".join(map(str, seeds))
        command = [*CLI, "train", *train_options(args, variant), "--seeds", seed_list]
        subprocess.run([*command, "--run-dir", str(args.out / variant.folder)], check=True, env=ENV)
    for run in runs:
        finish_and_evaluate(args, run)
    return runs


def mean_se(values: list[float]) -> tuple[float, float]:
    array = np.asarray(values, float)
    se = float(array.std(ddof=1) / np.sqrt(len(array))) if len(array) > 1 else float("nan")
    return float(array.mean()), se


def episodes(run: Path) -> list[dict]:
    from m2td3.run_folder import read_metrics

    return read_metrics(run, "episode")


def first_step_reaching(run: Path, target: float, until: int | None = None) -> int | None:
    return next(
        (
            int(e["step"])
            for e in episodes(run)
            if e["return"] >= target and (until is None or e["step"] <= until)
        ),
        None,
    )


def variant_result(
    variant: Variant, runs: list[Path], target: float | None, until: int | None = None
) -> dict:
    seeds = []
    for run in runs:
        last = json.loads((run / "evaluation" / "summary.json").read_text())["last"]
        seeds.append(
            {
                "seed": int(run.name.rsplit("__s", 1)[1]),
                "worst": last["worst"],
                "average": last["average"],
                "reference": last["reference"],
                "worst_omega": last["worst_omega"],
                "first_step_reaching_target": (
                    None if target is None else first_step_reaching(run, target, until)
                ),
            }
        )
    result = {"variant": variant.label, "seeds": seeds}
    for metric in ("worst", "average", "reference"):
        result[metric], result[f"{metric}_se"] = mean_se([s[metric] for s in seeds])
    return result


def markdown(results: list[dict], target: float | None) -> str:
    def cell(value: float, se: float) -> str:
        return f"{value:.1f}" if np.isnan(se) else f"{value:.1f} ± {se:.1f}"

    lines = [
        "| variant | seeds | R_worst | R_average | R_ref |",
        "|---|---|---|---|---|",
    ]
    for r in results:
        lines.append(
            f"| {r['variant']} | {len(r['seeds'])} | "
            + " | ".join(cell(r[m], r[f"{m}_se"]) for m in ("worst", "average", "reference"))
            + " |"
        )
    header = "| variant | seed | R_worst | R_average | R_ref | worst ω |"
    if target is not None:
        header += f" first step with return ≥ {target:g} |"
    lines += ["", header, "|" + "---|" * (header.count("|") - 1)]
    for r in results:
        for s in r["seeds"]:
            omega = ", ".join(f"{w:.3g}" for w in s["worst_omega"])
            row = (
                f"| {r['variant']} | {s['seed']} | {s['worst']:.1f} | {s['average']:.1f} | "
                f"{s['reference']:.1f} | ({omega}) |"
            )
            if target is not None:
                reached = s["first_step_reaching_target"]
                row += f" {'not reached' if reached is None else f'{reached:,}'} |"
            lines.append(row)
    return "\n".join(lines)


def curve_tables(variants: list[Variant], runs: dict[str, list[Path]]) -> tuple[str, dict]:
    """R_worst and R_average against training steps: mean ± s.e. over seeds at every step that
    all seeds of a variant have evaluated."""
    from m2td3.run_folder.summary import EvaluationSummary

    curves = {}
    for variant in variants:
        files = [run / "evaluation" / "summary.json" for run in runs[variant.label]]
        summaries = [EvaluationSummary.read(path) for path in files]
        steps = sorted(set.intersection(*({c.step for c in s.checkpoints} for s in summaries)))
        curves[variant.label] = {
            "steps": steps,
            **{
                metric: [mean_se([getattr(s.point(t), metric) for s in summaries]) for t in steps]
                for metric in ("worst", "average")
            },
        }
    lines = []
    for metric, name in (("worst", "R_worst"), ("average", "R_average")):
        labels = list(curves)
        lines += [f"{name} (mean ± s.e. over seeds)", "", "| step | " + " | ".join(labels) + " |"]
        lines.append("|---|" + "---|" * len(labels))
        for step in sorted(set().union(*(c["steps"] for c in curves.values()))):
            cells = []
            for label in labels:
                c = curves[label]
                if step in c["steps"]:
                    value, se = c[metric][c["steps"].index(step)]
                    cells.append(f"{value:.0f}" if np.isnan(se) else f"{value:.0f} ± {se:.0f}")
                else:
                    cells.append("—")
            lines.append(f"| {step:,} | " + " | ".join(cells) + " |")
        lines.append("")
    return "\n".join(lines), curves


def plot_curves(results: list[dict], runs: dict[str, list[Path]], path: Path) -> None:
    """Training episode return against steps: per variant, the mean over seeds of a trailing
    average (window 10 episodes), interpolated on a common step grid."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 4))
    for r in results:
        curves = []
        grid = None
        for run in runs[r["variant"]]:
            records = episodes(run)
            steps = np.array([e["step"] for e in records], float)
            returns = np.array([e["return"] for e in records], float)
            if len(returns) >= 10:  # trailing mean of 10 episodes (no zero padding at the ends)
                returns = np.convolve(returns, np.ones(10) / 10, mode="valid")
                steps = steps[9:]
            grid = np.linspace(0, steps.max(), 200) if grid is None else grid
            curves.append(np.interp(grid, steps, returns))
        ax.plot(grid, np.mean(curves, axis=0), label=r["variant"])
    ax.set_xlabel("environment steps")
    ax.set_ylabel("training episode return (mean over seeds)")
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenario", default="InvertedPendulum-1")
    parser.add_argument("--steps", type=int, default=100_000)
    parser.add_argument("--start-steps", type=int, default=10_000)
    parser.add_argument("--seeds", default="0-4")
    parser.add_argument("--variant", action="append", default=None)
    parser.add_argument("--target-return", type=float, default=None)
    parser.add_argument("--parallel", type=int, default=2)
    parser.add_argument(
        "--checkpoint-interval", type=int, default=None, help="Default: a quarter of --steps."
    )
    parser.add_argument(
        "--curve-episodes",
        type=int,
        default=None,
        help="Grade every checkpoint on --curve-points × this many episodes (learning curves).",
    )
    parser.add_argument("--curve-points", type=int, default=10)
    parser.add_argument(
        "--per-seed",
        action="store_true",
        help="Each seed its own `train --seed` process, --parallel at a time (not --seeds).",
    )
    parser.add_argument("--out", type=Path, default=Path("runs/learning_check"))
    parser.add_argument(
        "--at-step",
        type=int,
        default=None,
        help="Train nothing; evaluate every run's checkpoint at this step (of --steps runs).",
    )
    parser.add_argument(
        "--table-only",
        action="store_true",
        help="Train and evaluate nothing: the table of runs already trained and evaluated.",
    )
    args = parser.parse_args()
    if args.per_seed and args.at_step is not None:
        raise SystemExit("--at-step evaluates runs trained before; leave out --per-seed")
    variants = [Variant.parse(v) for v in args.variant or ["td3", "dr", "m2td3"]]
    seeds = parse_seeds(args.seeds)
    with ThreadPoolExecutor(args.parallel) as pool:
        if args.per_seed:  # seed by seed across variants, so that the first seeds finish first
            jobs = [(v, s) for s in seeds for v in variants]
            done = dict(zip(jobs, pool.map(lambda job: train_one_seed(args, *job), jobs)))
            all_runs = [[done[(v, s)] for s in seeds] for v in variants]
        else:
            all_runs = list(pool.map(lambda v: train_variant(args, v, seeds), variants))
    results = [
        variant_result(v, r, args.target_return, args.at_step) for v, r in zip(variants, all_runs)
    ]
    table = markdown(results, args.target_return)
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "table.md").write_text(table + "\n")
    by_label = {v.label: r for v, r in zip(variants, all_runs)}
    plot_curves(results, by_label, args.out / "curves.png")
    curves = None
    if args.curve_episodes:
        text, curves = curve_tables(variants, by_label)
        (args.out / "curves.md").write_text(text)
        runs = [str(r) for group in all_runs for r in group]
        subprocess.run(
            [*CLI, "report", *runs, "--out", str(args.out / "report")], check=True, env=ENV
        )
        table += "\n\n" + text
    summary = {
        "benchmark": "learning_check",
        "scenario": args.scenario,
        "steps": args.steps,
        "start_steps": args.start_steps,
        "evaluated_step": args.at_step or args.steps,
        "evaluation": (
            {"checkpoints": "all", "points": args.curve_points, "episodes": args.curve_episodes}
            if args.curve_episodes
            else {"checkpoints": "last", "points": 10, "episodes": 30}
        ),
        "results": results,
        "curves": curves,
    }
    (args.out / "results.json").write_text(json.dumps(summary, indent=1) + "\n")
    print(table)
    print(json.dumps(summary))


if __name__ == "__main__":
    main()
