"""A run's settings in a file (docs/experiments.md, "A run's settings in a file"): ``m2td3 train
--config FILE.toml`` with flags overriding it, ``--print-config`` writing what reads back into
the same config (a user scenario's inline definition included), each bad key or type one line
naming the key and its line before any folder exists, and the doc's example run as written: a
run re-created from its own ``--print-config`` is bit for bit the run."""

from __future__ import annotations

import re
from pathlib import Path

import pytest
from helpers import run_cli
from user_scenarios import HOPPER_LEG_FOOT

from m2td3.errors import M2TD3Error
from m2td3.run_folder import RunFolder, TrainConfig, read_config, read_metrics
from m2td3.workflows.settings import parse_settings, read_settings, settings_toml

DOC = Path(__file__).resolve().parent.parent / "docs" / "experiments.md"
TINY = {"start_steps": 100, "hidden": (16, 16), "batch_size": 32}


def one_line(action, *fragments: str) -> str:
    with pytest.raises(M2TD3Error) as caught:
        action()
    message = str(caught.value)
    assert "\n" not in message, message
    for fragment in fragments:
        assert fragment in message, message
    return message


@pytest.mark.parametrize(
    "config",
    [
        TrainConfig.create("Hopper-2", steps=300, overrides=TINY),
        TrainConfig.create(
            "Walker-1",
            preset="official-code",
            seed=7,
            steps=500,
            log_interval=50,
            overrides={"start_steps": 100, "target_omega_std": None},
        ),
        TrainConfig.create(HOPPER_LEG_FOOT, "dr", steps=300, checkpoint_interval=100),
    ],
    ids=["ours", "official-code", "user-scenario-inline"],
)
def test_print_config_reads_back_into_the_same_config(config):
    text = settings_toml(config)
    assert parse_settings(text).config() == config
    if config.scenario_definition:
        assert "[scenario]" in text and 'target = "foot_geom"' in text
    else:
        assert f'scenario = "{config.scenario}"' in text


def test_flags_override_the_file_and_set_goes_on_top_of_its_hyperparameters():
    file = parse_settings(
        'scenario = "Hopper-2"\nsteps = 300\nseeds = [0, 1]\n'
        "[hyperparameters]\nstart_steps = 100\nlr_actor = 1\n"
    )
    assert file.seeds == "0,1" and file.hyperparameters["lr_actor"] == 1.0
    flagged = file.overridden(seed=3, steps=None, hyperparameters={"batch_size": 32})
    assert flagged.seed == 3 and flagged.seeds is None and flagged.steps == 300
    assert flagged.hyperparameters == {"start_steps": 100, "lr_actor": 1.0, "batch_size": 32}
    config = flagged.config()
    assert (config.seed, config.hyperparameters.lr_actor) == (3, 1.0)
    assert type(config.hyperparameters.lr_actor) is float  # as --set lr_actor=1 reads it


@pytest.mark.parametrize(
    "text, fragments",
    [
        ('scenario = "Hopper-2"\nstep = 300\n', ["line 2: 'step' is not a setting", "steps"]),
        ('scenario = "Hopper-2"\nsteps = "300"\n', ["line 2: 'steps' must be an integer"]),
        ('scenario = "Hopper-2"\nsteps = 3.5\n', ["'steps' must be an integer, got 3.5"]),
        (
            'scenario = "Hopper-2"\n\n[hyperparameters]\nhiden = [16]\n',
            ["line 4: 'hyperparameters.hiden' is not a hyperparameter; allowed:"],
        ),
        (
            '[hyperparameters]\nhidden = "16,16"\nscenario_x = 1\n',
            ["line 2: 'hyperparameters.hidden' must be a list of integers"],
        ),
        ("[hyperparameters]\nstart_steps = true\n", ["'hyperparameters.start_steps' must be"]),
        ("[hyperparameters]\ngamma = 2.0\n", ["hyperparameter gamma must lie in [0, 1]"]),
        ("[evaluation]\nevery = 100\npoint = 2\n", ["line 3: 'evaluation.point' is not an"]),
        ("seed = 0\nseeds = [1, 2]\n", ["give seed or seeds, not both"]),
        ("scenario = 3\n", ["line 1: 'scenario' must be a scenario's name"]),
        ('scenario = "Hopper-2"\nsteps = 300\nsteps = 400\n', ["not TOML"]),
        (
            '[scenario]\nname = "UserTomlScenario"\nbase_env_id = "Hopper-v5"\n'
            "parameters = [{ label = 'leg', kind = 'mass', target = 'leg', low = 2, high = 2 }]\n",
            ["[scenario]", "parameters[0]", "low < high"],
        ),
    ],
    ids=[
        "unknown",
        "string-int",
        "float-int",
        "unknown-hp",
        "hp-type",
        "hp-bool",
        "hp-range",
        "evaluation-key",
        "seed-and-seeds",
        "scenario-type",
        "not-toml",
        "inline-scenario",
    ],
)
def test_a_bad_settings_file_is_one_line_naming_the_key_and_its_line(text, fragments):
    one_line(lambda: parse_settings(text, "mine.toml"), "mine.toml", *fragments)


def test_a_bad_file_stops_the_command_line_before_any_folder(tmp_path, capsys, monkeypatch):
    (tmp_path / "mine.toml").write_text('scenario = "Hopper-2"\nstesp = 300\n')
    monkeypatch.chdir(tmp_path)
    code, _, err = run_cli(["train", "--config", "mine.toml"], capsys, monkeypatch)
    assert (
        code == 2
        and err
        == "error: mine.toml, line 2: 'stesp' is not a setting; allowed: "
        "scenario, algorithm, preset, seed, steps, checkpoint_interval, state_interval, "
        "log_interval, seeds, hyperparameters, evaluation\n"
    )
    assert [p.name for p in tmp_path.iterdir()] == ["mine.toml"]
    code, _, err = run_cli(["train", "--config", "mine.toml", "--resume", "x"], capsys, monkeypatch)
    assert code == 2 and "--config starts a new run" in err
    one_line(lambda: read_settings(tmp_path / "absent.toml"), "--config", "cannot be read")


# -- the doc's example, as written ---------------------------------------------------------------
def doc_blocks() -> tuple[str, list[str]]:
    section = DOC.read_text().partition("## A run's settings in a file")[2].partition("\n## ")[0]
    (toml,) = re.findall(r"^```toml\n(.*?)^```", section, re.S | re.M)
    (bash,) = re.findall(r"^```bash\n(.*?)^```", section, re.S | re.M)
    return toml, bash.strip().splitlines()


@pytest.mark.long  # trains three tiny runs
def test_the_docs_config_file_example_runs_as_written(tmp_path, capsys, monkeypatch):
    toml, lines = doc_blocks()
    assert toml.startswith("# hopper.toml\n")
    (tmp_path / "hopper.toml").write_text(toml)
    monkeypatch.chdir(tmp_path)
    printed = []
    for line in lines:
        command, _, redirect = line.partition(" > ")
        args = command.split()
        assert args[0] == "m2td3"
        code, out, err = run_cli(args[1:], capsys, monkeypatch)
        assert code == 0, err
        printed.append(out)
        if redirect:
            (tmp_path / redirect.strip()).write_text(out)
    assert "seed = 1" in printed[1] and "start_steps = 50" in printed[1]
    assert "every = 300" in printed[1]  # the file's background evaluation, resolved
    first, again = (
        RunFolder(tmp_path / "runs/hopper-toml"),
        RunFolder(tmp_path / "runs/hopper-again"),
    )
    assert read_config(again) == read_config(first)
    assert read_config(first).hyperparameters.hidden == (16, 16)
    assert {s: first.policy(s).read_bytes() for s in first.policy_steps()} == {
        s: again.policy(s).read_bytes() for s in again.policy_steps()
    }
    assert [r["step"] for r in read_metrics(first, "eval")] == [300]  # [evaluation] ran
    # the doc's error example: its key on its line of this very file
    bad = toml.replace("hidden = [16, 16]", "hiden = [16, 16]")
    one_line(
        lambda: parse_settings(bad, "hopper.toml"),
        "hopper.toml, line 12: 'hyperparameters.hiden' is not a hyperparameter",
    )


# -- a sweep's plan from a file -------------------------------------------------------------------
SWEEP = """\
algorithms = ["m2td3", "dr"]
scenarios = ["Hopper-2", "user_scenarios:HOPPER_LEG_FOOT"]
seeds = [0, 1]
scale = 0.001
episodes = 2

[hyperparameters]  # every job
hidden = [16, 16]

[hyperparameters.dr]  # dr's jobs
lr_actor = 0.001

[hyperparameters.m2td3."UserHopperLegFoot"]  # one (algorithm, scenario)
n_candidates = 3
"""


def test_a_sweeps_plan_takes_hyperparameters_per_algorithm_and_scenario(tmp_path):
    from m2td3.workflows.settings import parse_sweep_settings
    from m2td3.workflows.sweep import plan_sweep

    file = parse_sweep_settings(SWEEP, "sweep.toml")
    planned = plan_sweep(
        algorithms=file.algorithms, scenarios=file.scenarios, seeds=file.seeds, scale=file.scale,
        episodes=file.episodes, root=tmp_path, hyperparameters=file.hyperparameters,
    )  # fmt: skip
    overrides = {(j.algorithm, j.scenario, j.seed): dict(j.overrides) for j in planned.jobs}
    assert len(overrides) == 8
    assert overrides[("m2td3", "Hopper-2", 0)] == {"hidden": "16,16", "start_steps": "100"}
    assert overrides[("dr", "Hopper-2", 1)]["lr_actor"] == "0.001"
    assert overrides[("m2td3", "UserHopperLegFoot", 1)]["n_candidates"] == "3"
    assert "n_candidates" not in overrides[("dr", "UserHopperLegFoot", 0)]
    config = next(j for j in planned.jobs if j.algorithm == "m2td3" and j.seed == 1).config()
    assert config.hyperparameters.hidden == (16, 16)
    typo = SWEEP.replace('m2td3."UserHopperLegFoot"', 'm2td3."UserHoperLegFoot"')
    one_line(
        lambda: plan_sweep(algorithms=file.algorithms, scenarios=file.scenarios, root=tmp_path,
                           hyperparameters=parse_sweep_settings(typo).hyperparameters),
        "[hyperparameters.m2td3.\"UserHoperLegFoot\"] names no (algorithm, scenario)",
    )  # fmt: skip
    one_line(
        lambda: parse_sweep_settings(SWEEP.replace("lr_actor", "lr_actr"), "sweep.toml"),
        "sweep.toml, line 11: 'hyperparameters.dr.lr_actr' is not a hyperparameter",
    )
    one_line(lambda: parse_sweep_settings("algorithms = 'td3'\n", "s.toml"), "line 1", "list")
    assert list(tmp_path.iterdir()) == []  # planning writes nothing


def test_sweep_config_from_the_command_line_flags_override_it(tmp_path, capsys, monkeypatch):
    (tmp_path / "sweep.toml").write_text(SWEEP)
    monkeypatch.chdir(tmp_path)
    args = ["sweep", "--config", "sweep.toml", "--seeds", "5", "--root", "runs", "--dry-run"]
    code, out, err = run_cli(args, capsys, monkeypatch)
    assert code == 0, err
    assert "plan: 4 jobs" in out  # 2 algorithms × 2 scenarios × the flag's one seed
    assert "UserHopperLegFoot__m2td3__s5" in out and "__s0" not in out
    assert "n_candidates=3" in out
