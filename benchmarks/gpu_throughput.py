"""Env-steps/s of M2TD3 on HalfCheetah-1 with K seeds per process on the default JAX device
(a GPU where one is installed: pip install "m2td3[cuda]") and on the CPU.

    python benchmarks/gpu_throughput.py [--ks 1 10 50] [--cpu-ks 1 10] [--steps 3000] \
        [--host-buffer-ks 10 50]

Each K trains K seeds in one process (``train_seeds``: K environments in lockstep, one vmapped
update); the rate is K × the logged env-steps/s after warm-up and compilation (steps > 2,000;
uniform actions until 1,000). The CPU figures run in a subprocess with JAX_PLATFORMS=cpu. Meant to
finish in about 8 minutes on a GPU machine (fewer --steps or --cpu-ks if not). On a GPU the
replay rows are mirrored on the device (``DeviceMirror``); ``--host-buffer-ks`` also measures those
K with the mirror off (``M2TD3_DEVICE_BUFFER=0``: mini-batches gathered on the host and copied
every step), to show what the mirror brings. The last line is JSON with the device name.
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
    parser.add_argument("--host-buffer-ks", type=int, nargs="*", default=[])
    parser.add_argument("--child-ks", type=int, nargs="*", help=argparse.SUPPRESS)
    args = parser.parse_args()
    import jax

    from m2td3.training.buffer import device_buffer_wanted

    if args.child_ks is not None:
        print(json.dumps(measure(args.child_ks, args.steps)))
        return
    device = jax.devices()[0]
    result = {
        "benchmark": "gpu_throughput",
        "device": f"{device.platform}: {device.device_kind}",
        "device_buffer": device_buffer_wanted(),
        "default_device": measure(args.ks, args.steps),
    }
    children = {
        "cpu": (args.cpu_ks, {"JAX_PLATFORMS": "cpu"}),
        "default_device_host_buffer": (args.host_buffer_ks, {"M2TD3_DEVICE_BUFFER": "0"}),
    }
    for name, (ks, env) in children.items():
        if ks:
            child = subprocess.run(
                [sys.executable, __file__, "--steps", str(args.steps), "--child-ks", *map(str, ks)],
                capture_output=True, text=True, env={**os.environ, **env},
            )  # fmt: skip
            result[name] = json.loads(child.stdout.strip().splitlines()[-1])
    print(json.dumps(result))


if __name__ == "__main__":
    main()
