"""The physics pair (issue 42): mujoco and mujoco-mjx of one release, or one line naming both."""

from __future__ import annotations

import tomllib
from pathlib import Path

import pytest

from m2td3.errors import M2TD3Error
from m2td3.scenarios import mjx_backend

PYPROJECT = tomllib.loads((Path(__file__).resolve().parents[1] / "pyproject.toml").read_text())


def test_a_mismatched_pair_is_refused_in_one_line_naming_both_versions():
    with pytest.raises(M2TD3Error) as refused:
        mjx_backend.check_version_pair("4.2.0", "4.1.0")
    message = str(refused.value)
    assert "\n" not in message
    assert "mujoco 4.2.0" in message and "mujoco-mjx 4.1.0" in message


def test_a_pair_of_one_minor_release_is_accepted():
    mjx_backend.check_version_pair("4.2.0", "4.2.3")
    mjx_backend.check_version_pair("4.2.1", None)  # mjx from a source checkout: no metadata


def test_backend_mjx_refuses_the_installed_mjx_when_it_does_not_match(monkeypatch):
    pytest.importorskip("mujoco.mjx")
    monkeypatch.setattr(mjx_backend, "installed_version", lambda name: "3.0.0")
    with pytest.raises(M2TD3Error, match=r"mujoco-mjx 3\.0\.0 installed"):
        mjx_backend.load_mjx()


def test_the_installed_pair_matches():
    mjx = mjx_backend.installed_version("mujoco-mjx")
    if mjx is None:
        pytest.skip("mujoco-mjx is not installed (the mjx extra)")
    mujoco = mjx_backend.installed_version("mujoco")
    assert mujoco is not None and mujoco.split(".")[:2] == mjx.split(".")[:2], (mujoco, mjx)


@pytest.mark.parametrize("extra", ["mjx", "dev"])
def test_the_extras_pin_mujoco_and_mjx_to_one_minor_release(extra):
    pins = {
        requirement.split(">=")[0]: requirement
        for requirement in PYPROJECT["project"]["optional-dependencies"][extra]
        if requirement.startswith("mujoco")
    }
    assert pins == {"mujoco": "mujoco>=4.2,<4.3", "mujoco-mjx": "mujoco-mjx>=4.2,<4.3"}
