"""The run folder, owned in one place: its layout and naming, atomic and verified files, the
config, full training states, logs, the writer lock and policy loading (docs/run-folder.md).

Nothing here imports training, evaluation or reporting; they all go through this package.
"""

from m2td3.run_folder.config import TrainConfig
from m2td3.run_folder.files import (
    atomic_write,
    crash_point,
    load_npz,
    load_pytree,
    read_json,
    save_pytree,
    sha256_of,
    write_bytes,
    write_json,
)
from m2td3.run_folder.layout import (
    ReportFolder,
    RunFolder,
    default_run_dir,
    run_folders,
    run_name,
)
from m2td3.run_folder.lock import exclusive
from m2td3.run_folder.logs import RunLogger, read_metrics
from m2td3.run_folder.policy import (
    Policy,
    env_spec,
    load_actor_params,
    load_adversary,
    load_policy,
    read_config,
    scenario_spec,
)
from m2td3.run_folder.state import clean_interrupted_writes, load_state, save_state

__all__ = [
    "Policy",
    "ReportFolder",
    "RunFolder",
    "RunLogger",
    "TrainConfig",
    "atomic_write",
    "clean_interrupted_writes",
    "crash_point",
    "default_run_dir",
    "env_spec",
    "exclusive",
    "load_actor_params",
    "load_adversary",
    "load_npz",
    "load_policy",
    "load_pytree",
    "load_state",
    "read_config",
    "read_json",
    "read_metrics",
    "run_folders",
    "run_name",
    "save_pytree",
    "save_state",
    "scenario_spec",
    "sha256_of",
    "write_bytes",
    "write_json",
]
