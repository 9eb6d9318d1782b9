"""Which robot and scaling fishlab runs (fishlab.scaling.choose_robot): the arguments, the
environment, Table I; a scaling identified for another robot file is refused where it is used."""

import math
import os
import re

import pytest

from fishlab.cli import main
from fishlab.config import ParameterError
from fishlab.experiment import simulation as sim
from fishlab.experiment.sweep import TrialSpec, _entry_key, load_sweep
from fishlab.metrics import MetricWindowWarning
from fishlab.params import RobotParams, data_path
from fishlab.scaling import (
    FOREIGN_ENV,
    ROBOT_ENV,
    SCALING_ENV,
    SCALING_FILE,
    ForeignScalingError,
    check_scaling_robot,
    choose_robot,
    controller_scaling,
    file_sha256,
)


@pytest.fixture(autouse=True)
def _no_choice_in_the_environment(monkeypatch):
    for name in (ROBOT_ENV, SCALING_ENV, FOREIGN_ENV):
        monkeypatch.delenv(name, raising=False)


@pytest.fixture
def mine(tmp_path):
    """A made-up robot file and a scaling file that names it (the shipped coefficients, with the
    provenance of the made-up robot: enough to test the check, not a fit)."""
    robot = tmp_path / "my_robot.toml"
    RobotParams.paper().with_values(body_mass=0.82, body_inertia=4.4e-4).save(robot, header=["made up"])
    scaling = tmp_path / "my_scaling.toml"
    text = SCALING_FILE.read_text()
    text = re.sub(r'robot_sha256 = "[0-9a-f]+"', f'robot_sha256 = "{file_sha256(robot)}"', text)
    scaling.write_text(text.replace('robot_file = "data/robot.toml"', f'robot_file = "{robot}"'))
    return robot, scaling


def test_without_arguments_or_variables_it_is_table_i_and_its_scaling():
    choice = choose_robot()
    assert choice.is_table_i and choice.is_default
    assert choice.robot == RobotParams.paper() and choice.scaling() is controller_scaling()
    assert "Table I" in choice.describe() and "identified for this robot" in choice.describe()


def test_a_copy_of_the_robot_file_is_the_same_robot(tmp_path):
    copy = tmp_path / "copy.toml"
    copy.write_bytes(data_path("robot.toml").read_bytes())
    choice = choose_robot(copy)
    assert choice.is_table_i and choice.scaling() is controller_scaling()


def test_a_scaling_for_another_robot_is_refused_unless_allowed(mine):
    robot, scaling = mine
    choice = choose_robot(robot)  # no scaling of its own: the shipped one is Table I's
    assert not choice.is_table_i and "ANOTHER robot" in choice.describe()
    with pytest.raises(ForeignScalingError) as err:
        choice.scaling()
    text = str(err.value)
    assert str(SCALING_FILE) in text and "robot_sha256" in text and str(robot) in text
    assert "fishlab scaling --robot" in text and "--scaling unit" in text
    assert "--allow-foreign-scaling" in text
    assert choose_robot(robot, allow_foreign=True).scaling() is controller_scaling()
    assert choose_robot(robot, "unit").scaling() is None
    own = choose_robot(robot, scaling)
    assert own.scaling() is controller_scaling(scaling) and "identified for this robot" in own.describe()
    with pytest.raises(ForeignScalingError):  # and the other way round: its scaling on Table I
        choose_robot(None, scaling).scaling()


def test_a_variant_scaling_is_not_its_base_robot_file():
    with pytest.raises(ForeignScalingError, match="robot variant 'slender_body_yaw'"):
        check_scaling_robot(data_path("scaling_slender_body_yaw.toml"), data_path("robot.toml"))


def test_missing_files_are_named(tmp_path):
    with pytest.raises(ParameterError, match=r"robot=.*nope.toml: no such robot file"):
        choose_robot(tmp_path / "nope.toml")
    with pytest.raises(ParameterError, match="no such scaling file"):
        choose_robot(None, tmp_path / "nope.toml")


def test_the_environment_chooses_for_the_library_defaults(monkeypatch, mine):
    robot, scaling = mine
    monkeypatch.setenv(ROBOT_ENV, str(robot))
    assert choose_robot().robot_file == robot.resolve()
    with pytest.raises(ForeignScalingError):  # FISHLAB_ROBOT without its FISHLAB_SCALING
        sim.resolve_scaling("identified")
    trial = sim.run_trial("pid", duration=2.0)  # the PID needs no scaling
    assert trial.info["robot"].source == str(robot.resolve()) and trial.info["robot"].body_mass == 0.82
    monkeypatch.setenv(SCALING_ENV, str(scaling))
    used, text = sim.resolve_scaling("identified")
    assert used is controller_scaling(scaling) and str(scaling.resolve()) in text
    monkeypatch.setenv(SCALING_ENV, "unit")
    assert sim.resolve_scaling("identified")[0] is None


def test_specs_record_the_choice_when_made(monkeypatch, mine):
    robot, scaling = mine
    plain = TrialSpec("backstepping", 0, duration=5.0)
    assert plain.robot_file is None and plain.scaling == "identified" and plain.allow_foreign_scaling is False
    monkeypatch.setenv(ROBOT_ENV, str(robot))
    monkeypatch.setenv(SCALING_ENV, str(scaling))
    spec = TrialSpec("backstepping", 0, duration=5.0)
    assert spec.robot_file == str(robot.resolve()) and spec.scaling == str(scaling.resolve())
    assert spec.hash() != plain.hash()
    # plain data is taken as it says (a worker never chooses): robot_file None is Table I
    assert TrialSpec.from_dict(plain.to_dict()) == plain and TrialSpec.from_json(spec.to_json()) == spec
    assert spec.validate().trial_kwargs()["robot"].body_mass == 0.82
    # the robot file's contents are part of the cache key
    key = _entry_key(spec, "code")
    robot.write_text(robot.read_text().replace("0.82", "0.83"))
    assert _entry_key(spec, "code") != key
    with pytest.raises(ForeignScalingError):  # its scaling no longer names it
        spec.validate()


def test_a_spec_with_a_foreign_scaling_is_refused(mine):
    robot, _ = mine
    with pytest.raises(ForeignScalingError):
        TrialSpec("backstepping", 0, robot_file=str(robot)).validate()
    TrialSpec("backstepping", 0, robot_file=str(robot), allow_foreign_scaling=True).validate()
    TrialSpec("backstepping", 0, robot_file=str(robot), scaling="unit").validate()


def test_cli_trial_takes_the_robot_and_scaling(capsys, mine):
    robot, scaling = mine
    assert main(["trial", "backstepping", "--duration", "3", "--robot", str(robot)]) == 2
    err = capsys.readouterr().err
    assert "--scaling" in err and "robot_sha256" in err and "another robot" in err
    trial = ["trial", "backstepping", "--duration", "3", "--robot", str(robot)]
    assert main([*trial, "--scaling", str(scaling)]) == 0
    out = capsys.readouterr().out
    assert f"robot {robot.resolve()}" in out and "identified for this robot" in out
    assert main(["trial", "pid", "--duration", "3", "--robot", str(robot)]) == 0  # the PID has no scaling
    assert main([*trial, "--allow-foreign-scaling"]) == 0
    assert "ANOTHER robot" in capsys.readouterr().out


def test_cli_simulate_scaling_needs_the_averaged_model(capsys, mine):
    robot, scaling = mine
    assert main(["simulate", "--duration", "2", "--scaling", str(scaling)]) == 2
    assert "--model averaged" in capsys.readouterr().err
    assert main(["simulate", "--duration", "2", "--robot", str(robot), "--scaling", str(scaling),
                 "--model", "averaged"]) == 0  # fmt: skip
    assert "v_cx = " in capsys.readouterr().out


# --- the fin stays in the servo range ----------------------------------------------------------------
def test_a_bias_that_sweeps_the_fin_out_of_the_servo_range_is_refused(tmp_path):
    with pytest.raises(ParameterError) as err:
        TrialSpec("pid", 0, gamma0_deg=160.0).validate()
    text = str(err.value)
    assert "gamma0_deg = 160" in text and "amplitude_max_deg = 40" in text and "[120, 200] deg" in text
    assert "angle_max_deg" in text and '"fin_beat.amplitude_max_deg" = 20' in text
    TrialSpec("pid", 0, gamma0_deg=160.0, robot={"fin_beat.amplitude_max_deg": 20.0}).validate()
    with pytest.raises(ParameterError, match="gamma0_deg = 30"):
        TrialSpec("pid", 0, gamma0_deg=30.0).validate()
    spec = tmp_path / "bad.toml"
    spec.write_text('[sweep]\ncontrollers = ["pid"]\nseeds = [0]\n[axes]\ngamma0_deg = [45.0, 160.0]\n')
    with pytest.raises(ParameterError, match=rf"{re.escape(str(spec))}: TrialSpec.gamma0_deg = 160"):
        load_sweep(spec)


def test_the_studies_cap_the_amplitude_bound_as_before(robot):
    from fishlab.experiment import robustness
    from fishlab.experiment.sweep import bias_amplitude_cap
    from fishlab.scaling import robot_at_bias

    assert bias_amplitude_cap(robot, 30.0) == 30.0 and bias_amplitude_cap(robot, 60.0) == 40.0
    case = next(c for c in robustness.robustness_cases(robot) if c.study == "bias" and "30" in c.case)
    built = case.specs([0], 5.0)[0].trial_kwargs()["robot"]
    assert built == robot_at_bias(robot, math.radians(30.0)).with_values(source=built.source)  # bitwise


# --- metrics whose window does not fit -----------------------------------------------------------------
def test_a_trial_shorter_than_a_metric_window_gives_nan_with_a_warning():
    trial = sim.run_trial("pid", duration=10.0)
    with pytest.warns(MetricWindowWarning, match=r"steady-state window \(40 s.*10 s run"):
        assert math.isnan(trial.steady_state_orientation_error_deg())
    with pytest.warns(MetricWindowWarning, match=r"t >= 150 s starts after the 10 s trial"):
        assert math.isnan(trial.orientation_error_after_deg(150.0))
    assert math.isfinite(sim.run_trial("pid", duration=41.0).steady_state_orientation_error_deg())


def test_cli_sweep_runs_the_chosen_robot(capsys, tmp_path, mine):
    robot, scaling = mine
    spec = tmp_path / "spec.toml"
    spec.write_text('[sweep]\nname = "mine"\ncontrollers = ["backstepping", "pid"]\nseeds = [0]\n'
                    'duration = 2.0\n')
    out = tmp_path / "cache"
    sweep = ["sweep", str(spec), "--scheduler", "serial", "--out", str(out), "--robot", str(robot)]
    assert main(sweep) == 2  # backstepping with Table I's scaling on my robot: refused before any trial
    assert "robot_sha256" in capsys.readouterr().err and not out.exists()
    assert main([*sweep, "--scaling", str(scaling)]) == 0
    text = capsys.readouterr().out
    assert "identified for this robot" in text and f"robot_file {robot.resolve()}" in text
    rows = [line for line in (out / "trials.jsonl").read_text().splitlines() if line.strip()]
    assert len(rows) == 2 and all(str(robot.resolve()) in row for row in rows)
    assert all(name not in os.environ for name in (ROBOT_ENV, SCALING_ENV))  # restored after the command
