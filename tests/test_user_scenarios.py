"""Your own uncertainty set is a scenario like ours (docs/scenarios.md, "Your own uncertainty
set"): a user scenario defined in a module (tests/user_scenarios.py) is trained from Python (by
name and by value) and from the command line (``MODULE:NAME`` both ways, a scenario file), stopped
and resumed in a new process that never imports that module, evaluated there with two workers,
reported and verified, every time with the bits of the same scenario built in this process; a 4-D
one is budgeted by the stated rule, planned and priced, trained and evaluated on 2 points per
dimension; a sweep's job gets the scenario as a file; every refusal is one line before any folder
exists; and the doc's section runs as written."""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from helpers import run_cli
from user_scenarios import HOPPER_FOUR, HOPPER_LEG_FOOT  # registers UserHopperLegFoot

import m2td3
from m2td3.errors import M2TD3Error
from m2td3.evaluation.cost import MEASURED_ADAPTIVE_SHARE, adaptive_share, grid_cost
from m2td3.run_folder import ReportFolder, RunFolder, TrainConfig, read_config, read_json
from m2td3.run_folder.grid import GridEvaluation
from m2td3.scenarios import (
    SCENARIOS,
    Parameter,
    Scenario,
    get_scenario,
    register_scenario,
    scenario_definition,
    scenario_from_text,
)
from m2td3.scenarios.catalog import USER_SCENARIOS, budget_for_dim

TESTS = Path(__file__).resolve().parent
DOC = TESTS.parent / "docs" / "scenarios.md"
NAME = HOPPER_LEG_FOOT.name
TINY = {"start_steps": 100, "hidden": (16, 16), "batch_size": 32}
RUN = {"steps": 300, "checkpoint_interval": 150, "log_interval": 100}
CLI_RUN = [
    "--steps",
    "300",
    "--checkpoint-interval",
    "150",
    "--log-interval",
    "100",
    "--set",
    "start_steps=100",
    "--set",
    "hidden=16,16",
    "--set",
    "batch_size=32",
    "--no-progress",
]


def new_process(*args: str, cwd: Path, pythonpath: bool = False) -> subprocess.CompletedProcess:
    """``m2td3 ARGS`` in a fresh interpreter: nothing registered in it; ``pythonpath``: the
    user's module (tests/user_scenarios.py) importable there, else it cannot be imported."""
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    env["OMP_NUM_THREADS"] = "1"
    if pythonpath:
        env["PYTHONPATH"] = str(TESTS)
    return subprocess.run(
        [sys.executable, "-m", "m2td3.cli", *args],
        cwd=cwd,
        env=env,
        capture_output=True,
        text=True,
        timeout=600,
    )


def ok(done: subprocess.CompletedProcess) -> str:
    assert done.returncode == 0, done.stderr[-3000:]
    return done.stdout


def policy_bytes(run_dir: Path) -> dict[int, bytes]:
    folder = RunFolder(run_dir)
    return {step: folder.policy(step).read_bytes() for step in folder.policy_steps()}


def one_line(action, *fragments: str) -> str:
    with pytest.raises(M2TD3Error) as caught:
        action()
    message = str(caught.value)
    assert "\n" not in message, message
    for fragment in fragments:
        assert fragment in message, message
    return message


def stop_at_first_checkpoint(snapshot: m2td3.Snapshot) -> str | None:
    return "stop" if snapshot.event == "checkpoint" else None


@pytest.fixture(scope="module")
def folders(tmp_path_factory) -> Path:
    return tmp_path_factory.mktemp("user_scenarios")


@pytest.fixture(scope="module")
def reference(folders) -> m2td3.Run:
    """The user scenario trained from Python by its registered name, uninterrupted."""
    return m2td3.train(NAME, run_dir=folders / "python", **RUN, **TINY)


# -- a scenario is data ---------------------------------------------------------------------------
def test_a_user_scenarios_config_records_its_whole_definition_ours_stay_as_they_were():
    config = TrainConfig.create(HOPPER_LEG_FOOT, steps=300)
    saved = config.to_json()
    definition = saved["scenario_definition"]
    assert definition["base_env_id"] == "Hopper-v5" and definition["budget"] is None
    assert [p["target"] for p in definition["parameters"]] == ["leg", "foot_geom"]
    assert definition["reference"] == list(HOPPER_LEG_FOOT.uncertainty_set.reference)
    assert TrainConfig.from_json(json.loads(json.dumps(saved))) == config
    assert TrainConfig.create(NAME, steps=300) == config  # by name: the same config
    assert "scenario_definition" not in TrainConfig.create("Hopper-2", steps=300).to_json()


def test_a_recorded_scenario_whose_name_means_another_here_is_one_line():
    saved = TrainConfig.create(HOPPER_LEG_FOOT, steps=300).to_json()
    other = json.loads(json.dumps(saved))
    other["scenario_definition"]["parameters"][0]["high"] = 6.0
    one_line(
        lambda: TrainConfig.from_json(other, "RUN/config.json"),
        "run config RUN/config.json",
        f"its scenario {NAME!r} differs from the scenario "
        "registered under that name in this process",
    )
    built_in = json.loads(json.dumps(saved))
    built_in["scenario_definition"]["name"] = built_in["scenario"] = "Hopper-2"
    one_line(lambda: TrainConfig.from_json(built_in), "that name is a built-in scenario's")
    code = json.loads(json.dumps(saved))  # a folder from elsewhere naming code to import
    code["scenario_definition"]["base_env_id"] = "never_imported_module:Hopper-v5"
    one_line(lambda: TrainConfig.from_json(code), "names a module to import")
    moved = json.loads(json.dumps(saved))
    moved["scenario_definition"]["reference"][0] += 0.5  # another model file gave these
    one_line(lambda: TrainConfig.from_json(moved), "reference", "is not what the installed model")


def test_names_in_process_registrations_and_values_are_the_same_scenario():
    assert get_scenario(NAME) is HOPPER_LEG_FOOT
    assert scenario_from_text(f"user_scenarios:{NAME}") is HOPPER_LEG_FOOT  # the registered name
    assert scenario_from_text("user_scenarios:HOPPER_LEG_FOOT") == HOPPER_LEG_FOOT  # the value
    assert m2td3.register_scenario is register_scenario
    one_line(
        lambda: m2td3.train(
            Scenario(NAME, "Hopper-v5", (Parameter("leg mass", "mass", "leg", 1.0, 9.0),)),
            steps=300,
        ),
        f"m2td3/{NAME}-v0 is already registered with a different scenario",
    )
    one_line(
        lambda: get_scenario("NotRegisteredAnywhere"),
        "unknown scenario",
        "FILE.json",
        "MODULE:NAME",
    )


# -- every refusal one line, before any folder exists ---------------------------------------------
def _definition(**changes) -> dict:
    data = scenario_definition(HOPPER_LEG_FOOT)
    data = {**data, "name": "UserFileScenario", "reference": None, **changes}
    return {k: v for k, v in data.items() if v is not None}


LEG = {"label": "leg mass", "kind": "mass", "target": "leg", "low": 1.0, "high": 5.0}


@pytest.mark.parametrize(
    "data, fragments",
    [
        ({"name": "X", "parameters": [LEG]}, ["field 'base_env_id' is missing"]),
        (_definition(colour="red"), ["unknown field 'colour'"]),
        (_definition(parameters=[{**LEG, "low": "1"}]), ["parameters[0].low must be a finite"]),
        (
            _definition(parameters=[{**LEG, "low": 2.0, "high": 2.0}]),
            ["parameters[0]", "low < high"],
        ),
        (_definition(parameters=[{**LEG, "target": "shin"}]), ["no body named 'shin'", "foot"]),
        (
            _definition(parameters=[LEG, {**LEG, "label": "leg 2"}]),
            ["'leg mass' and 'leg 2' both write the mass of body 'leg'"],
        ),
        (
            _definition(parameters=[LEG, {**LEG, "target": "foot"}]),
            ["label 'leg mass' is given twice"],
        ),
        (_definition(base_env_id="Hoppper-v5"), ["base_env_id 'Hoppper-v5'"]),
        (_definition(parameters=[{**LEG, "size": 3}]), ["parameters[0]: unknown field 'size'"]),
        (_definition(budget=1.5), ["budget must be a whole number"]),
        (_definition(base_env_id="os:Hopper-v5"), ["names a module to import"]),
        (_definition(base_env_id="CartPole-v1"), ["'CartPole-v1' is not a MuJoCo environment"]),
    ],
    ids=[
        "missing",
        "unknown",
        "type",
        "low-equals-high",
        "outside-model",
        "shared-field",
        "same-label",
        "bad-base",
        "unknown-parameter-field",
        "budget",
        "module-in-base-id",
        "not-mujoco",
    ],
)
def test_a_bad_scenario_file_is_one_line_naming_the_field_before_any_folder(
    data, fragments, tmp_path, capsys, monkeypatch
):
    path = tmp_path / "mine.json"
    path.write_text(json.dumps(data))
    monkeypatch.chdir(tmp_path)
    code, _, err = run_cli(["train", "--scenario", str(path), *CLI_RUN], capsys, monkeypatch)
    assert code == 2 and err.count("\n") == 1, err
    assert f"scenario file {path}" in err
    for fragment in fragments:
        assert fragment in err, err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["mine.json"]  # no folder made
    assert "UserFileScenario" not in USER_SCENARIOS


@pytest.mark.parametrize(
    "parameter, fragment",
    [
        (Parameter("shin mass", "mass", "shin", 1.0, 2.0), "no body named 'shin'"),
        (Parameter("floor", "friction", "floor_geom", 1.0, 2.0), "no geom named 'floor_geom'"),
        (Parameter("leg again", "mass", 3, 1.0, 2.0), "both write the mass of body 'leg'"),
    ],
    ids=["body-outside-model", "geom-outside-model", "shared-field"],
)
def test_from_python_a_bad_scenario_is_one_line_before_any_folder(parameter, fragment, tmp_path):
    bad = Scenario("UserBadOne", "Hopper-v5", (Parameter("leg", "mass", "leg", 1, 2), parameter))
    one_line(lambda: m2td3.train(bad, steps=300, run_dir=tmp_path / "run"), fragment)
    one_line(lambda: m2td3.evaluate(lambda obs: obs[:, :3] * 0, bad, points=2), fragment)
    assert not (tmp_path / "run").exists() and "UserBadOne" not in USER_SCENARIOS
    one_line(lambda: Parameter("leg", "mass", "leg", 2.0, 2.0), "low < high", "[2.0, 2.0]")


def test_a_user_force_setting_is_refused_in_one_line():
    from m2td3.scenarios import ForceScenario

    mine = ForceScenario("MyPush", "Hopper-v5", "torso", ("x",))
    one_line(lambda: m2td3.train(mine, steps=300), "your own force settings are not accepted")


# -- Python and the command line, resumed and evaluated where the module is unknown --------------
@pytest.mark.long
def test_trained_from_python_by_value_equals_by_name(folders, reference):
    by_value = m2td3.train(HOPPER_LEG_FOOT, run_dir=folders / "by_value", **RUN, **TINY)
    assert by_value.config == reference.config
    assert policy_bytes(by_value.path) == policy_bytes(reference.path)


@pytest.mark.long  # end-to-end: new processes, trainings
def test_stopped_and_resumed_in_a_process_that_cannot_import_the_module(folders, reference):
    stopped = m2td3.train(
        NAME, run_dir=folders / "stopped", callbacks=[stop_at_first_checkpoint], **RUN, **TINY
    )
    assert not stopped.finished
    done = new_process("train", "--resume", str(stopped.path), "--no-progress", cwd=folders)
    assert NAME in ok(done)
    assert stopped.finished
    assert policy_bytes(stopped.path) == policy_bytes(reference.path)
    probe = new_process("train", "--scenario", "user_scenarios:HOPPER_LEG_FOOT", cwd=folders)
    assert "cannot import module 'user_scenarios'" in probe.stderr  # it really is unknown there


@pytest.mark.long  # end-to-end: new processes, trainings
@pytest.mark.parametrize("form", ["module-attribute", "module-name", "file"])
def test_trained_from_the_command_line_equals_python(form, folders, reference):
    if form == "file":
        spec = folders / "legfoot.json"
        spec.write_text(json.dumps(scenario_definition(HOPPER_LEG_FOOT)))
        scenario, pythonpath = str(spec), False  # the file alone: no module anywhere
    else:
        attribute = "HOPPER_LEG_FOOT" if form == "module-attribute" else NAME
        scenario, pythonpath = f"user_scenarios:{attribute}", True
    if form == "module-name":  # the resolved settings only (the same config, no training)
        printed = ok(
            new_process(
                "train",
                "--scenario",
                scenario,
                *CLI_RUN,
                "--print-config",
                cwd=folders,
                pythonpath=True,
            )
        )
        (folders / "printed.toml").write_text(printed)
        from m2td3.workflows.settings import read_settings

        assert read_settings(folders / "printed.toml").config() == reference.config
        return
    run_dir = folders / f"cli-{form}"
    ok(
        new_process(
            "train",
            "--scenario",
            scenario,
            *CLI_RUN,
            "--run-dir",
            str(run_dir),
            cwd=folders,
            pythonpath=pythonpath,
        )
    )
    assert read_config(RunFolder(run_dir)) == reference.config
    assert policy_bytes(run_dir) == policy_bytes(reference.path)


@pytest.mark.long  # end-to-end: new processes, trainings
def test_evaluated_with_two_workers_reported_and_verified_in_a_new_process(folders, reference):
    run_dir = folders / "by_value"  # the same policy as the reference's (checked above)
    if not run_dir.exists():
        pytest.skip("needs test_trained_from_python_by_value_equals_by_name's run")
    out = ok(
        new_process(
            "evaluate",
            str(run_dir),
            "--points",
            "2",
            "--episodes",
            "2",
            "--workers",
            "2",
            "--oversubscribe",
            "--no-progress",
            cwd=folders,
        )
    )
    assert f"on {NAME}" in out
    here = reference.evaluate(points=2, episodes=2, workers=1)  # built in this process
    there = GridEvaluation.load(RunFolder(run_dir).grid(300))
    np.testing.assert_array_equal(there.returns, here.grid.returns)
    assert here.worst_omega.keys() == {"leg mass", "foot friction"}
    reported = ok(
        new_process("report", str(run_dir), "--out", str(folders / "report"), cwd=folders)
    )
    assert NAME in reported
    assert (folders / "report" / f"learning_curves_{NAME}.png").exists()
    assert "match their SHA-256" in ok(new_process("verify", str(run_dir), cwd=folders))


def test_evaluate_any_function_on_a_user_scenario():
    zero = m2td3.evaluate(
        lambda obs: np.zeros((len(obs), 3)), HOPPER_LEG_FOOT, points=2, episodes=1
    )
    assert zero.scenario == NAME and zero.grid.returns.shape[0] == 4
    assert (
        m2td3.evaluate(lambda obs: np.zeros((len(obs), 3)), NAME, points=2, episodes=1).worst
        == zero.worst
    )


# -- the print-config round trip: a run re-created from its own folder ---------------------------
@pytest.mark.long  # end-to-end: new processes, trainings
def test_a_run_recreated_from_print_config_is_bit_identical(folders, reference):
    printed = ok(
        new_process("train", "--resume", str(reference.path), "--print-config", cwd=folders)
    )
    assert "[scenario]" in printed and "[[scenario.parameters]]" in printed
    (folders / "again.toml").write_text(printed)
    again = folders / "again"
    ok(
        new_process(
            "train",
            "--config",
            str(folders / "again.toml"),
            "--run-dir",
            str(again),
            "--no-progress",
            cwd=folders,
        )
    )
    assert read_config(RunFolder(again)) == reference.config
    assert policy_bytes(again) == policy_bytes(reference.path)


# -- any dimension ---------------------------------------------------------------------------------
def test_budgets_beyond_3d_follow_the_stated_rule():
    assert [budget_for_dim(d) for d in (1, 2, 3, 4, 5)] == [2e6, 4e6, 5e6, 6e6, 7e6]
    assert [
        s.checkpoint_interval
        for s in (SCENARIOS["Hopper-1"], SCENARIOS["Hopper-2"], SCENARIOS["Hopper-3"])
    ] == [100_000, 200_000, 250_000]
    assert (HOPPER_FOUR.budget_steps, HOPPER_FOUR.checkpoint_interval) == (6_000_000, 300_000)
    own = Scenario("UserOwnBudget", "Hopper-v5", HOPPER_FOUR.parameters, budget=40_000)
    assert (own.budget_steps, own.checkpoint_interval) == (40_000, 2_000)


def test_a_4d_scenario_is_planned_and_priced(tmp_path):
    from m2td3.workflows.sweep import plan_sweep, scenario_option

    assert adaptive_share(4) == MEASURED_ADAPTIVE_SHARE[3]
    assert grid_cost(HOPPER_FOUR, 10, 30)["n_points"] == 10_000
    planned = plan_sweep(
        algorithms=["m2td3"],
        scenarios=["user_scenarios:HOPPER_FOUR"],
        seeds="0",
        scale=0.001,
        episodes=2,
        root=tmp_path / "sweep",
    )
    assert "4-D Ω, not measured: the 3-D share" in planned.text
    assert planned.jobs[0].steps == 6_000 and planned.jobs[0].scenario == "UserHopper4"
    train = planned.jobs[0].specs(tmp_path / "sweep")[0]
    file = Path(train["settings"]["scenario"])  # the job's process reads the definition
    assert file == tmp_path / "sweep" / "scenarios" / "UserHopper4.json"
    assert read_json(file) == scenario_definition(HOPPER_FOUR)
    assert scenario_option("Hopper-2", tmp_path) == "Hopper-2"


def test_a_tiny_4d_run_trains_and_evaluates_on_2_points_a_dimension(folders):
    run = m2td3.train(
        HOPPER_FOUR,
        run_dir=folders / "four",
        steps=200,
        checkpoint_interval=200,
        log_interval=100,
        evaluate_every=200,  # the background evaluator's process rebuilds it from config.json
        eval_points=2,
        eval_episodes=1,
        **TINY,
    )
    (curve_point,) = run.metrics("eval")
    assert curve_point["step"] == 200
    worst = run.evaluate(points=2, episodes=1, workers=1)
    assert worst.grid.returns.shape[0] == 2**4 and len(worst.worst_omega) == 4
    assert read_config(RunFolder(run.path)).scenario_definition["name"] == "UserHopper4"


# -- the doc's section, as written ----------------------------------------------------------------
def doc_blocks() -> dict[str, str]:
    section = DOC.read_text().partition("## Your own uncertainty set")[2].partition("\n## ")[0]
    blocks = dict(re.findall(r"^```python\n# (\S+\.py|use)\n(.*?)^```", section, re.S | re.M))
    blocks["bash"] = re.findall(r"^```bash\n(.*?)^```", section, re.S | re.M)[0]
    return blocks


@pytest.mark.long  # end-to-end: new processes, trainings
def test_the_docs_user_scenario_section_runs_as_written(tmp_path, monkeypatch, capsys):
    blocks = doc_blocks()
    assert set(blocks) == {"my_scenarios.py", "use", "bash"}, blocks.keys()
    (tmp_path / "my_scenarios.py").write_text(blocks["my_scenarios.py"])
    monkeypatch.chdir(tmp_path)
    monkeypatch.syspath_prepend(str(tmp_path))
    exec(compile(blocks["use"], f"{DOC}, Your own uncertainty set", "exec"), {"__name__": "doc"})
    assert capsys.readouterr().out.count("WorstCase(scenario='HopperLegFoot'") == 2
    assert m2td3.load_run(tmp_path / "runs" / "legfoot").finished
    for line in blocks["bash"].strip().splitlines():
        args = line.split()
        assert args[0] == "m2td3"
        code, _, err = run_cli(args[1:], capsys, monkeypatch)
        assert code == 0, err
    assert "HopperLegFoot" in ReportFolder(tmp_path / "reports" / "legfoot").table_md.read_text()
    assert read_config(RunFolder(tmp_path / "runs" / "legfoot-cli")).scenario == "HopperLegFoot"


def test_m2td3_scenarios_lists_registered_ones_apart(capsys, monkeypatch):
    code, out, _ = run_cli(["scenarios", "user_scenarios:HOPPER_FOUR"], capsys, monkeypatch)
    assert code == 0
    paper, _, yours = out.partition("Your scenarios (registered here)")
    assert "Hopper-2" in paper and "UserHopper4" not in paper
    assert "UserHopper4" in yours and NAME in yours and "6,000,000" in yours


# -- a sweep of it, and any policy's evaluation of it ---------------------------------------------
SWEEP = """\
algorithms = ["m2td3"]
scenarios = ["user_scenarios:HOPPER_LEG_SMALL"]
seeds = [0]
episodes = 1

[hyperparameters]
start_steps = 100
hidden = [16, 16]
batch_size = 32
"""


@pytest.mark.long  # a sweep's job: a training and its evaluation in processes of their own
def test_a_sweep_of_a_user_scenario_runs_its_jobs_from_the_recorded_definition(
    tmp_path, capsys, monkeypatch
):
    (tmp_path / "sweep.toml").write_text(SWEEP)
    monkeypatch.chdir(tmp_path)
    monkeypatch.delenv("PYTHONPATH", raising=False)  # the jobs' processes cannot import it
    code, out, err = run_cli(
        ["sweep", "--config", "sweep.toml", "--root", "sw"], capsys, monkeypatch
    )
    assert code == 0, err + out
    job = tmp_path / "sw" / "UserHopperLeg__m2td3__s0"
    config = read_config(RunFolder(job))
    assert config.steps == 1_000 and config.checkpoint_interval == 50  # its own budget
    assert (tmp_path / "sw" / "scenarios" / "UserHopperLeg.json").exists()
    assert "UserHopperLeg" in ReportFolder(tmp_path / "sw" / "report").table_md.read_text()
    here = m2td3.train(
        get_scenario("UserHopperLeg"),
        run_dir=tmp_path / "here",
        steps=1_000,
        checkpoint_interval=50,
        state_interval=50,
        start_steps=100,
        hidden=(16, 16),
        batch_size=32,
    )
    assert here.config == config
    assert policy_bytes(here.path) == policy_bytes(job)  # the numbers of the in-process run


@pytest.mark.long  # two new processes: an external policy evaluated, then reported
def test_any_policy_evaluated_on_a_scenario_file_and_reported_in_a_new_process(tmp_path):
    (tmp_path / "zero_policy.py").write_text(
        "import numpy as np\n\n\ndef act(obs):\n    return np.zeros((len(obs), 3))\n"
    )
    spec = tmp_path / "legfoot.json"
    spec.write_text(json.dumps(scenario_definition(HOPPER_LEG_FOOT)))
    out = ok(
        new_process(
            "evaluate",
            "--policy",
            "zero_policy.py:act",
            "--scenario",
            str(spec),
            "--points",
            "2",
            "--episodes",
            "1",
            "--label",
            "zero",
            "--out",
            "ext",
            "--no-progress",
            cwd=tmp_path,
        )
    )
    assert "results: ext" in out
    reported = ok(new_process("report", "ext", "--out", "rep", cwd=tmp_path))
    assert NAME in reported and "zero" in reported
    here = m2td3.evaluate(
        lambda obs: np.zeros((len(obs), 3)), HOPPER_LEG_FOOT, points=2, episodes=1
    )
    there = GridEvaluation.load(next((tmp_path / "ext").rglob("*.npz")))
    np.testing.assert_array_equal(there.returns, here.grid.returns)


# -- the mjx backend, where its family is covered -------------------------------------------------
def test_mjx_refuses_a_user_scenario_of_a_family_it_does_not_cover_in_one_line():
    pytest.importorskip("mujoco.mjx")
    from m2td3.scenarios import OmegaVectorEnv

    ant = Scenario("UserAntTorso", "Ant-v5", (Parameter("torso mass", "mass", "torso", 0.1, 1.0),))
    one_line(lambda: OmegaVectorEnv(2, ant, backend="mjx"), "Ant")


@pytest.mark.long  # compiles the jitted grid on CPU
def test_a_user_scenario_run_is_evaluated_on_mjx_in_a_new_process(tmp_path):
    pytest.importorskip("mujoco.mjx")
    pole = Scenario(
        "UserPendulumPole", "InvertedPendulum-v5", (Parameter("pole", "mass", "pole", 2.0, 9.0),)
    )
    run = m2td3.train(pole, run_dir=tmp_path / "pole", steps=200, log_interval=100, **TINY)
    out = ok(
        new_process(
            "evaluate",
            str(run.path),
            "--backend",
            "mjx",
            "--points",
            "2",
            "--episodes",
            "1",
            "--no-progress",
            cwd=tmp_path,
        )
    )
    assert "on UserPendulumPole" in out and "mjx backend" in out
    grid = GridEvaluation.load(RunFolder(run.path).on_backend("mjx").grid(200))
    assert grid.meta["backend"] == "mjx" and grid.returns.shape[0] == 2


def test_a_4d_grid_is_checked_against_the_cost_gate_and_memory_before_any_work():
    def zero(obs):
        return np.zeros((len(obs), 3))

    one_line(
        lambda: m2td3.evaluate(zero, HOPPER_FOUR, points=10, episodes=400),
        "4,000,400 episodes", "give yes=True to start it",
    )  # fmt: skip
    one_line(
        lambda: m2td3.evaluate(zero, HOPPER_FOUR, points=400, episodes=30),
        "on the 4-D scenario UserHopper4", "of memory",
    )  # fmt: skip
