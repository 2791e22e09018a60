"""Offscreen video of a policy at a chosen ω (MP4 through imageio-ffmpeg, or GIF)."""

from __future__ import annotations

import os
import warnings
from pathlib import Path

import numpy as np
from numpy.typing import ArrayLike

from m2td3.errors import M2TD3Error
from m2td3.evaluation.engine import Policy
from m2td3.scenarios import get_scenario
from m2td3.scenarios.vector import OmegaVectorEnv

VIDEO_SUFFIXES = (".mp4", ".gif")


def render_video(
    act: Policy,
    scenario: str,
    omega: np.ndarray | None,
    path: Path,
    seed: int = 0,
    max_steps: int = 1000,
    fps: int = 30,
) -> tuple[Path, float]:
    """Roll out one deterministic episode with offscreen rendering; returns (path, return).

    The OpenGL backend is ``MUJOCO_GL`` (default here: ``egl``; ``osmesa`` also works).
    """
    path = Path(path)
    if path.suffix.lower() not in VIDEO_SUFFIXES:
        raise M2TD3Error(f"video file must end in {' or '.join(VIDEO_SUFFIXES)}, got {path.name}")
    os.environ.setdefault("MUJOCO_GL", "egl")
    import imageio.v2 as imageio

    env = OmegaVectorEnv(1, get_scenario(scenario), render_mode="rgb_array")
    try:
        obs, _ = env.reset(seed=[seed], options=None if omega is None else {"omega": [omega]})
        frames: list[ArrayLike] = [_frame(env)]  # imageio's type for a frame
        total, done, t = 0.0, False, 0
        while not done and t < max_steps:
            obs, reward, terminated, truncated, _ = env.step(np.asarray(act(obs)).reshape(1, -1))
            total += float(reward[0])
            done, t = bool(terminated[0] or truncated[0]), t + 1
            frames.append(_frame(env))
    finally:
        env.close()
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.stem}.tmp{path.suffix}")
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message="os.fork", category=RuntimeWarning)  # ffmpeg
        if path.suffix.lower() == ".gif":
            imageio.mimsave(tmp, frames[::2], duration=2 / fps, loop=0)
        else:
            imageio.mimsave(tmp, frames, fps=fps, macro_block_size=1)
    tmp.replace(path)
    return path, total


def _frame(env: OmegaVectorEnv) -> np.ndarray:
    """The one sub-env's frame (an env made with ``render_mode="rgb_array"`` renders one)."""
    frames = env.render()
    assert frames is not None
    return frames[0]
