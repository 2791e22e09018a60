"""A video of a run's policy at a chosen ω, or at the worst grid point of its evaluation, as
``m2td3 render`` runs it: the OpenGL backend and ffmpeg probed before any work, one line when
either is missing or a context cannot be made."""

from __future__ import annotations

import ctypes.util
import os
import shutil
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from m2td3.errors import M2TD3Error
from m2td3.evaluation.render import render_video
from m2td3.evaluation.runs import read_evaluation_summary
from m2td3.run_folder import RunFolder, exclusive, load_policy, read_config
from m2td3.scenarios import get_scenario

#: What offscreen rendering needs, by MUJOCO_GL backend (Debian/Ubuntu package names).
RENDER_HELP = (
    "MUJOCO_GL=egl needs libegl1 (and a GPU or Mesa's EGL: libegl-mesa0), MUJOCO_GL=osmesa "
    "needs libosmesa6, MUJOCO_GL=glfw needs a display"
)


def check_render_backend(suffix: str) -> None:
    """One line, before any work, when the OpenGL backend or ffmpeg that a video needs is not
    there (instead of a traceback from deep inside MuJoCo or imageio)."""
    backend = os.environ.get("MUJOCO_GL", "egl").lower()
    if backend == "glfw" and not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")):
        raise M2TD3Error(
            "MUJOCO_GL=glfw renders into a window and needs a display (DISPLAY is not set); "
            "use MUJOCO_GL=egl (Debian/Ubuntu: apt-get install libegl1) or MUJOCO_GL=osmesa "
            "(apt-get install libosmesa6)"
        )
    library = {"osmesa": ("OSMesa", "libosmesa6"), "egl": ("EGL", "libegl1")}.get(backend)
    if library and ctypes.util.find_library(library[0]) is None:
        raise M2TD3Error(
            f"MUJOCO_GL={backend} needs the {library[0]} library, which is not installed "
            f"(Debian/Ubuntu: apt-get install {library[1]}); {RENDER_HELP}"
        )
    if suffix == ".mp4":
        exe = os.environ.get("IMAGEIO_FFMPEG_EXE")
        if exe and not (Path(exe).is_file() and os.access(exe, os.X_OK)) and not shutil.which(exe):
            raise M2TD3Error(
                f"cannot run ffmpeg: IMAGEIO_FFMPEG_EXE={exe} is not an executable; unset it to "
                "use imageio-ffmpeg's own, or install ffmpeg (Debian/Ubuntu: apt-get install "
                "ffmpeg); or write a .gif"
            )
        if not exe:
            try:
                import imageio_ffmpeg

                imageio_ffmpeg.get_ffmpeg_exe()
            except (ImportError, RuntimeError):
                raise M2TD3Error(
                    "cannot write an .mp4: no ffmpeg found; pip install imageio-ffmpeg, or install "
                    "ffmpeg (Debian/Ubuntu: apt-get install ffmpeg); or write a .gif"
                ) from None


def is_gl_error(error: BaseException) -> bool:
    kind = f"{type(error).__module__}.{type(error).__name__}"
    return kind.startswith(("mujoco.", "OpenGL.", "glfw.")) or "OpenGL" in str(error)


def render(
    run_dir: str | os.PathLike[str],
    omega: str | Sequence[float] | None = None,
    *,
    worst: bool = False,
    checkpoint: int | str = "last",
    out: str | os.PathLike[str] | None = None,
    seed: int = 0,
) -> tuple[Path, float, np.ndarray]:
    """Write a video of the run's policy at ``checkpoint`` at ω (``omega``: values or a
    comma-separated string) or, with ``worst``, at the worst grid point of its evaluation;
    returns the video's path, the episode's return and the ω it ran at."""
    out = None if out is None else Path(out)
    check_render_backend(out.suffix.lower() if out else ".mp4")
    run = RunFolder(Path(run_dir))
    config = read_config(run)
    if (omega is None) == (not worst):
        raise M2TD3Error("give exactly one of --omega VALUES or --worst")
    text = str(checkpoint)
    if text != "last" and not text.isdigit():
        raise M2TD3Error(f"--checkpoint takes last or a step number, got {checkpoint!r}")
    if worst:
        value = np.asarray(read_evaluation_summary(run).last.worst_omega)
    else:
        assert omega is not None  # exactly one of omega and worst (checked above)
        try:
            items = omega.split(",") if isinstance(omega, str) else omega
            value = np.array([float(v) for v in items])
        except (TypeError, ValueError):
            raise M2TD3Error(f"--omega takes comma-separated numbers, got {omega!r}") from None
    value = get_scenario(config.scenario).uncertainty_set.validate(value)
    policy = load_policy(run, "last" if text == "last" else int(text))
    label = "_".join(f"{v:.3g}" for v in value)
    path = out or run.video(label)
    with exclusive(run.lock_file, "run folder"):
        try:
            path, total = render_video(policy, config.scenario, value, path, seed)
        except M2TD3Error:
            raise
        except Exception as error:  # an OpenGL context that could not be made
            if not is_gl_error(error):
                raise
            backend = os.environ.get("MUJOCO_GL", "egl")
            raise M2TD3Error(
                f"cannot render with MUJOCO_GL={backend}: {type(error).__name__}: "
                f"{str(error).splitlines()[0] if str(error) else ''}; {RENDER_HELP}"
            ) from None
    return path, total, value
