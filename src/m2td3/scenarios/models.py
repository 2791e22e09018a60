"""The stock Gymnasium MuJoCo v5 environments that scenarios are built on, loaded quietly.

Gymnasium's HalfCheetah model file sets the compiler attribute ``settotalmass``, which MuJoCo
deprecates with a warning printed at every load (every ``m2td3 scenarios``, every evaluation
worker). The package ships the same model with that attribute replaced by each body's explicit
inertial (mass, centre, orientation, principal inertia) copied from the stock compiled model at
round-trip float precision, so the compiled model is bit-identical to the stock one (tested over
every numeric array) and the warning never arises. Nothing is filtered.
"""

from __future__ import annotations

import xml.etree.ElementTree as ET
from pathlib import Path
from typing import Any

import gymnasium as gym
import mujoco
from gymnasium.envs.registration import EnvCreator, VectorEnvCreator

from m2td3.errors import M2TD3Error

ASSETS = Path(__file__).parent / "assets"

#: Base env id -> the model file loaded in place of Gymnasium's default one.
QUIET_MODEL_FILES: dict[str, Path] = {"HalfCheetah-v5": ASSETS / "half_cheetah.xml"}


def env_creator(base_env_id: str) -> EnvCreator | VectorEnvCreator:
    """What ``gymnasium.make(base_env_id)`` calls to build the bare env: the registered entry
    point, imported when it is a ``"module:attr"`` name, used as it is when it is a callable."""
    entry_point = gym.spec(base_env_id).entry_point
    if entry_point is None:  # gymnasium.make refuses it too
        raise M2TD3Error(f"{base_env_id} is registered without an entry point")
    if isinstance(entry_point, str):
        return gym.envs.registration.load_env_creator(entry_point)
    return entry_point


def make_base_env(base_env_id: str, **kwargs: Any) -> gym.Env:
    """The bare environment class (no TimeLimit), built as ``gymnasium.make`` would; a model
    file from :data:`QUIET_MODEL_FILES` replaces the default one unless ``xml_file`` is given."""
    creator = env_creator(base_env_id)
    arguments = {**gym.spec(base_env_id).kwargs, **kwargs}
    if base_env_id in QUIET_MODEL_FILES and "xml_file" not in arguments:
        arguments["xml_file"] = str(QUIET_MODEL_FILES[base_env_id])
    env = creator(**arguments)
    if not isinstance(env, gym.Env):  # an entry point of vector envs
        raise M2TD3Error(f"{base_env_id} builds a {type(env).__name__}, not one gymnasium.Env")
    return env


def _numbers(values: Any) -> str:
    return " ".join(repr(float(v)) for v in values)  # repr round-trips every float64 exactly


def explicit_inertia_xml(stock_xml: Path) -> str:
    """The model of ``stock_xml`` with ``settotalmass`` replaced by explicit body inertials.

    Compiling the stock file (here, once) prints MuJoCo's deprecation warning; the text returned
    does not. This is how ``assets/half_cheetah.xml`` was written (a test regenerates it)."""
    stock = mujoco.MjModel.from_xml_path(str(stock_xml))
    parser = ET.XMLParser(target=ET.TreeBuilder(insert_comments=True))
    tree = ET.parse(stock_xml, parser)
    compiler = tree.getroot().find("compiler")
    assert compiler is not None, f"{stock_xml} has no <compiler> element"
    compiler.attrib.pop("settotalmass")
    # "auto": a body's inertia comes from its explicit inertial (all of them have one below).
    compiler.set("inertiafromgeom", "auto")
    for body in tree.getroot().iter("body"):
        index = mujoco.mj_name2id(stock, mujoco.mjtObj.mjOBJ_BODY, body.get("name"))
        inertial = ET.Element(
            "inertial",
            {
                "pos": _numbers(stock.body_ipos[index]),
                "quat": _numbers(stock.body_iquat[index]),
                "mass": repr(float(stock.body_mass[index])),
                "diaginertia": _numbers(stock.body_inertia[index]),
            },
        )
        body.insert(0, inertial)
    ET.indent(tree, space="  ")
    header = (
        f"<!-- Gymnasium's {stock_xml.name} with compiler attribute settotalmass replaced by\n"
        "     the explicit inertial of every body, copied from the compiled stock model\n"
        "     (written by m2td3.scenarios.models.explicit_inertia_xml). Gymnasium's file\n"
        "     describes the state and the actuators. -->\n"
    )
    return header + ET.tostring(tree.getroot(), encoding="unicode") + "\n"


def gymnasium_model_file(name: str) -> Path:
    """A model file shipped with Gymnasium's MuJoCo environments, e.g. ``half_cheetah.xml``."""
    import gymnasium.envs.mujoco as gym_mujoco

    return Path(gym_mujoco.__file__).parent / "assets" / name
