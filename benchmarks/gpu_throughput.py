"""Env-steps/s of M2TD3 on HalfCheetah-1 with K seeds per process on the default JAX device
(a GPU where one is installed: pip install "m2td3[cuda]") and on the CPU.

    python benchmarks/gpu_throughput.py [--ks 1 10 50] [--cpu-ks 1 10] [--steps 3000]

Each K trains K seeds in one process (``train_seeds``: K environments in lockstep, one vmapped
update); the rate is K × the logged env-steps/s after warm-up and compilation (steps > 2,000;
uniform actions until 1,000). The CPU figures run in a subprocess with JAX_PLATFORMS=cpu. Meant to
finish in about 8 minutes on a GPU machine (fewer --steps or --cpu-ks if not). The last line is
JSON with the device name.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

os.environ.setdefault("XLA_PYTHON_CLIENT_PREALLOCATE", "false")


def measure(ks: list[int], steps: int) -> dict[str, float]:
    from m2td3.run_folder import TrainConfig, read_metrics
    from m2td3.training.loop import train_seeds

    rates = {}
    with tempfile.TemporaryDirectory() as tmp:
        for k in ks:
            config = TrainConfig.create(
                "HalfCheetah-1", "m2td3", steps=steps, log_interval=250,
                overrides={"start_steps": 1000},
            )  # fmt: skip
            dirs = [Path(tmp) / f"k{k}_{s}" for s in range(k)]
            train_seeds(config, list(range(k)), dirs)
            windows = [r for r in read_metrics(dirs[0], "train") if r["step"] > 2000]
            rate = len(windows) / sum(1.0 / r["steps_per_second"] for r in windows)
            rates[str(k)] = round(k * rate, 1)
            print(f"K = {k}: {rates[str(k)]} env-steps/s", file=sys.stderr)
    return rates


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--ks", type=int, nargs="+", default=[1, 10, 50])
    parser.add_argument("--cpu-ks", type=int, nargs="*", default=[1, 10])
    parser.add_argument("--steps", type=int, default=3000)
    parser.add_argument("--cpu-only-child", action="store_true", help=argparse.SUPPRESS)
    args = parser.parse_args()
    import jax

    if args.cpu_only_child:
        print(json.dumps(measure(args.cpu_ks, args.steps)))
        return
    device = jax.devices()[0]
    result = {
        "benchmark": "gpu_throughput",
        "device": f"{device.platform}: {device.device_kind}",
        "default_device": measure(args.ks, args.steps),
    }
    if args.cpu_ks:
        child = subprocess.run(
            [sys.executable, __file__, "--cpu-only-child", "--steps", str(args.steps),
             "--cpu-ks", *map(str, args.cpu_ks)],
            capture_output=True, text=True, env={**os.environ, "JAX_PLATFORMS": "cpu"},
        )  # fmt: skip
        result["cpu"] = json.loads(child.stdout.strip().splitlines()[-1])
    print(json.dumps(result))


if __name__ == "__main__":
    main()
