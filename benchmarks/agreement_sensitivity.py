"""How sensitive the agreement check with the authors' agent is (issue 32).

Each perturbation changes one thing in a copy of OUR learner (its hyperparameters through
``dataclasses.replace``, or a wrapper around its compiled ``update``), never theirs and never
``src/``; then the update-level check of ``benchmarks/official_updates.py`` runs both agents on
the same mini-batches and stops at the first difference beyond float32 drift. Reported per
perturbation: the update at which the check goes red (0-based, ``first_red``) and why, or
``never`` within N updates. An unperturbed run first, which must stay green through all N.

    python benchmarks/agreement_sensitivity.py --official-dir /tmp/official-M2TD3 \\
        --scenario HalfCheetah-1 --updates 40 --out runs/agreement_sensitivity

The perturbations (``PERTURBATIONS``): γ + 0.1 %; the target-action noise, the target-ω noise,
the target-action clip, the target-ω clip, τ, each learning rate ± 10 %; the frequency
momentum 1/(T_last ± 1) instead of 1/T_last; ties for the worst candidate to the first index
instead of the last; and for SoftM2TD3 the Σ_ω decay (D2) over 10 % more steps, or starting one
step late. The schedule is the check's (``--episode-every``, ``EPISODE_LENGTHS``, ``TIES``,
``--critic-bias``: their ``p_bias``). Prints a table and, last, one JSON line; writes
``OUT/sensitivity_<algorithms>_n<N>.json``; the exit status is 1 when the unperturbed run goes
red or a perturbation never does.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import platform
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

os.environ.update(
    {
        "OMP_NUM_THREADS": "1",
        "MKL_NUM_THREADS": "1",
        "XLA_FLAGS": "--xla_cpu_multi_thread_eigen=false intra_op_parallelism_threads=1",
    }
)
if __package__:  # imported as benchmarks.<name> (the tests)
    from benchmarks import official_updates
else:  # run as a script: its folder is first on sys.path
    import official_updates


@dataclasses.dataclass(frozen=True)
class Perturbation:
    name: str
    overrides: dict[str, Any] = dataclasses.field(default_factory=dict)  # × the preset's value
    perturb: Callable[[Any], None] | None = None  # changes our side of the pair after the build
    algorithms: tuple[str, ...] = ("m2td3", "soft-m2td3")


def frequency_length(shift: int) -> Callable[[Any], None]:
    """Our update divides the frequency update's momentum by T_last + shift (at least 1):
    ``last_episode_length`` is read by nothing else in the update (algorithms/m2td3.py)."""

    def perturb(pair: Any) -> None:
        update = pair.algorithm.update

        def shifted(state: Any, rows: Any, step: Any, length: Any) -> Any:
            return update(state, rows, step, max(int(length) + shift, 1))

        pair.algorithm = dataclasses.replace(pair.algorithm, update=shifted)

    return perturb


def scaled(name: str, factor: float) -> dict[str, Any]:
    return {name: ("×", factor)}


PERTURBATIONS: tuple[Perturbation, ...] = (
    Perturbation("γ +0.1 %", scaled("gamma", 1.001)),
    Perturbation("target-action noise +10 %", scaled("target_action_noise", 1.1)),
    Perturbation("target-action noise −10 %", scaled("target_action_noise", 0.9)),
    Perturbation("target-ω noise +10 %", scaled("target_omega_std", 1.1)),
    Perturbation("target-ω noise −10 %", scaled("target_omega_std", 0.9)),
    Perturbation("target-action clip +10 %", scaled("target_action_clip", 1.1)),
    Perturbation("target-action clip −10 %", scaled("target_action_clip", 0.9)),
    Perturbation("target-ω clip +10 %", scaled("target_omega_clip", 1.1)),
    Perturbation("target-ω clip −10 %", scaled("target_omega_clip", 0.9)),
    Perturbation("τ +10 %", scaled("tau", 1.1)),
    Perturbation("τ −10 %", scaled("tau", 0.9)),
    Perturbation("lr_actor +10 %", scaled("lr_actor", 1.1)),
    Perturbation("lr_actor −10 %", scaled("lr_actor", 0.9)),
    Perturbation("lr_critic +10 %", scaled("lr_critic", 1.1)),
    Perturbation("lr_critic −10 %", scaled("lr_critic", 0.9)),
    Perturbation("lr_omega +10 %", scaled("lr_omega", 1.1)),
    Perturbation("lr_omega −10 %", scaled("lr_omega", 0.9)),
    Perturbation("frequency momentum 1/(T+1)", perturb=frequency_length(1)),
    Perturbation("frequency momentum 1/(T−1)", perturb=frequency_length(-1)),
    Perturbation("ties to the first index", {"worst_ties_to_last": False}),
    Perturbation(
        "Σ_ω decay over 10 % more steps",
        scaled("omega_std_decay_fraction", 1.1),
        algorithms=("soft-m2td3",),
    ),
    Perturbation("Σ_ω decay one step late", {"start_steps": ("+", 1)}, algorithms=("soft-m2td3",)),
)


def resolve(overrides: dict[str, Any], algorithm: str, start_steps: int) -> dict[str, Any]:
    """The overrides as values: ("×", f) of the official-code preset's value, ("+", n) added."""
    from m2td3.algorithms import preset_hyperparameters

    hp = preset_hyperparameters("official-code", algorithm).replace(start_steps=start_steps)
    out = {}
    for name, value in overrides.items():
        if isinstance(value, tuple):
            op, amount = value
            base = getattr(hp, name)
            value = base * amount if op == "×" else base + amount
        out[name] = value
    return out


def run_one(args: argparse.Namespace, algorithm: str, p: Perturbation | None) -> dict[str, Any]:
    overrides = resolve(p.overrides, algorithm, args.start_steps) if p else {}
    started = time.perf_counter()
    result = official_updates.check_updates(
        args.official_dir,
        args.scenario,
        algorithm,
        args.updates,
        seed=args.seed,
        start_steps=args.start_steps,
        steps=args.steps,
        episode_every=args.episode_every,
        ours_overrides=overrides,
        lengths=args.lengths,
        ties=tuple(args.ties),
        critic_bias=args.critic_bias,
        perturb=p.perturb if p else None,
        stop_at_first=True,
        cases=False,
    )
    first = result["first_red"]
    return {
        "algorithm": algorithm,
        "perturbation": p.name if p else "none",
        "overrides": overrides,
        "first_red": first,
        "why": result["failures"][0] if result["failures"] else "",
        "updates": result["updates"],
        "exact_ties": result["exact_ties"],
        "episode_starts": result["episode_starts"],
        "refreshed": result["refreshed"],
        "seconds": round(time.perf_counter() - started, 1),
    }


def table(rows: list[dict[str, Any]], updates: int) -> str:
    algorithms = sorted({r["algorithm"] for r in rows}, key=["m2td3", "soft-m2td3"].index)
    names = list(dict.fromkeys(r["perturbation"] for r in rows))
    cell = {(r["algorithm"], r["perturbation"]): r for r in rows}
    lines = [
        "| perturbation | " + " | ".join(f"{a}: red at update" for a in algorithms) + " |",
        "|---|" + "---|" * len(algorithms),
    ]
    for name in names:
        cells = []
        for a in algorithms:
            r = cell.get((a, name))
            if r is None:
                cells.append("–")
            else:
                first = f"never (N = {updates})" if r["first_red"] is None else str(r["first_red"])
                reason = short_reason(r["why"])
                cells.append(first + (f" ({reason})" if reason else ""))
        lines.append(f"| {name} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def short_reason(why: str) -> str:
    """What went red first: the quantities named in the failure, without their numbers."""
    if not why:
        return ""
    if why.startswith("episode start"):
        return "refresh"
    names = []
    for part in why.split(": ", 1)[-1].split("; "):
        if part.startswith("worst candidate"):
            names.append("k'" + (" (exact tie)" if "exact tie" in part else ""))
            continue
        head = part.split(" max|Δ|")[0].split(": ")[0].split(" |Δ|")[0].split(" 5")[0]
        head = head.split(" 9")[0].replace(" (rel)", "")
        names.append(head.strip())
    return ", ".join(dict.fromkeys(names))


def main(argv: list[str] | None = None) -> dict[str, Any]:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--official-dir", type=Path, required=True)
    parser.add_argument("--scenario", default="HalfCheetah-1")
    parser.add_argument("--algorithms", default="m2td3,soft-m2td3")
    parser.add_argument("--updates", type=int, default=40)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--start-steps", type=int, default=10_000)
    parser.add_argument("--steps", type=int, default=100_000)
    parser.add_argument("--episode-every", type=int, default=4)
    parser.add_argument("--lengths", choices=("episodes", "cycle"), default="episodes")
    parser.add_argument(
        "--ties", default=",".join(map(str, official_updates.TIES)), help="comma list, or ''"
    )
    parser.add_argument("--critic-bias", type=float, default=0.0, help="their network.p_bias")
    parser.add_argument("--only", action="append", default=[], help="perturbation names")
    parser.add_argument("--out", type=Path, default=Path("runs/agreement_sensitivity"))
    args = parser.parse_args(argv)
    args.ties = [int(t) for t in args.ties.split(",") if t]
    algorithms = [a for a in args.algorithms.split(",") if a]
    chosen = [p for p in PERTURBATIONS if not args.only or p.name in args.only]
    code = commit()  # the code the runs import, before they start (others may commit meanwhile)
    rows = []
    for algorithm in algorithms:
        for p in [None, *chosen]:
            if p is not None and algorithm not in p.algorithms:
                continue
            row = run_one(args, algorithm, p)
            rows.append(row)
            first = "never" if row["first_red"] is None else row["first_red"]
            print(f"{algorithm:10s} {row['perturbation']:32s} red at {first} ({row['seconds']} s)"
                  f" {row['why'][:160]}", flush=True)  # fmt: skip
    text = table(rows, args.updates)
    baseline_red = [r for r in rows if r["perturbation"] == "none" and r["first_red"] is not None]
    missed = [r for r in rows if r["perturbation"] != "none" and r["first_red"] is None]
    summary = {
        "command": " ".join(
            [Path(sys.argv[0]).name, *(argv if argv is not None else sys.argv[1:])]
        ),
        "commit": code,
        "machine": platform.processor() or platform.machine(),
        "load_average": os.getloadavg(),
        "scenario": args.scenario,
        "updates": args.updates,
        "episode_every": args.episode_every,
        "lengths": args.lengths,
        "episode_lengths": official_updates.EPISODE_LENGTHS,
        "ties": args.ties,
        "critic_bias": args.critic_bias,
        "rows": rows,
        "baseline_green": not baseline_red,
        "all_red": not missed,
        "ok": not baseline_red and not missed,
    }
    args.out.mkdir(parents=True, exist_ok=True)
    name = f"sensitivity_{'_'.join(algorithms)}_n{args.updates}.json"
    (args.out / name).write_text(json.dumps(summary, indent=1, default=float) + "\n")
    print(text)
    print(json.dumps(summary, default=float))
    if not summary["ok"]:
        raise SystemExit(1)
    return summary


def commit() -> str:
    root = Path(__file__).resolve().parents[1]
    out = subprocess.run(
        ["git", "rev-parse", "--short", "HEAD"], cwd=root, capture_output=True, text=True
    )
    dirty = subprocess.run(
        ["git", "status", "--porcelain", "--", "benchmarks/official_updates.py",
         "benchmarks/agreement_sensitivity.py", "src/m2td3/algorithms"],
        cwd=root, capture_output=True, text=True,
    ).stdout.strip()  # fmt: skip
    return out.stdout.strip() + ("+dirty" if dirty else "")


if __name__ == "__main__":
    main()
