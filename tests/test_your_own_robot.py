"""The README's "Your own robot" steps, walked with a made-up robot: record the identification
protocol on the emulator, identify, fit the scaling, run a trial, run notebook 06 (fast mode).
Each step must use the user's robot and scaling, never Table I's.

Shortened where it costs time and not meaning: half the protocol's experiments (both fins, both
amplitudes, the two extreme power-to-recovery ratios), the fast identification's bootstrap, a 30 s
trial and notebook 06 in fast mode. Marked slow: minutes on two cores.
"""

import math

import pytest

from fishlab.cli import main
from fishlab.config import ParameterError
from fishlab.control.protocol import IdentificationProtocol
from fishlab.hardware.live import Session
from fishlab.identification.design import IdentificationDesign, design_grid
from fishlab.params import RobotParams
from fishlab.reproduce import FailedCellsError, reproduce
from fishlab.scaling import FOREIGN_ENV, ROBOT_ENV, SCALING_ENV, ForeignScalingError, check_scaling_robot
from fishlab.sessionlog import read_session

pytestmark = pytest.mark.slow


def test_your_own_robot_end_to_end(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)  # the README's relative file names
    for name in (ROBOT_ENV, SCALING_ENV, FOREIGN_ENV):
        monkeypatch.delenv(name, raising=False)

    # 1. the robot file
    RobotParams.paper().with_values(body_mass=0.82, body_inertia=4.4e-4).save(
        "my_robot.toml", header=["My robot, made up for the test"])
    mine = RobotParams.from_toml("my_robot.toml")

    # 3. record the identification protocol on the emulator (no port, no camera)
    design = IdentificationDesign.default().shortened()
    full = design_grid(mine, design)
    zetas = (min(z for *_, z in full), max(z for *_, z in full))
    protocol = IdentificationProtocol(mine, design, grid=[g for g in full if g[2] in zetas])
    session = Session(protocol, robot=mine, log_root=tmp_path / "sessions")
    recorded = session.run(protocol.duration + 2)
    assert recorded.reason == "completed" and session.emulator is not None
    header, _ = read_session(recorded.log_dir)
    assert header["mode"] == "emulator" and header["robot"]["body_mass"] == 0.82  # the emulator ran my robot

    # 4. identify C_D, C_L, C_M, lambda into a new robot file
    assert main(["identify", "--session", str(recorded.log_dir), "--robot", "my_robot.toml",
                 "--out", "my_robot_identified.toml", "--fast"]) == 0  # fmt: skip
    out = capsys.readouterr().out
    assert f"known values from {(tmp_path / 'my_robot.toml').resolve()}" in out
    assert "true column: the emulated robot's values" in out and "| true |" in out
    identified = RobotParams.from_toml("my_robot_identified.toml")
    assert identified.body_mass == 0.82 and identified.body_inertia == 4.4e-4  # copied from my file
    for key in ("drag_coef", "lift_coef", "moment_coef", "normal_force_coef"):
        assert math.isclose(getattr(identified, key), getattr(mine, key), rel_tol=0.1), key

    # 5. the scaling functions of the identified robot
    assert main(["scaling", "--write", "--robot", "my_robot_identified.toml", "--out", "my_scaling.toml"]) == 0  # noqa: E501
    capsys.readouterr()
    check_scaling_robot("my_scaling.toml", "my_robot_identified.toml")  # made for it ...
    with pytest.raises(ForeignScalingError):
        check_scaling_robot("my_scaling.toml", "my_robot.toml")  # ... and for no other robot

    # 6. a trial on it: Table I's scaling is refused, its own is used
    trial = ["trial", "backstepping", "--duration", "30", "--robot", "my_robot_identified.toml"]
    assert main(trial) == 2
    assert "robot_sha256" in capsys.readouterr().err
    assert main([*trial, "--scaling", "my_scaling.toml"]) == 0
    out = capsys.readouterr().out
    assert "robot my_robot_identified.toml" in out
    assert "scaling my_scaling.toml (identified for this robot)" in out

    # 6. notebook 06, as `FISHLAB_ROBOT=... FISHLAB_SCALING=... fishlab reproduce --keep-going` runs it
    monkeypatch.setenv(ROBOT_ENV, "my_robot_identified.toml")
    monkeypatch.setenv(SCALING_ENV, "my_scaling.toml")
    monkeypatch.setenv("FISHLAB_RESULTS", str(tmp_path / "results_mine"))  # restored after the test
    monkeypatch.setenv("FISHLAB_HEADLESS", "1")
    try:
        summary = reproduce(tmp_path / "results_mine", only=["06_"], fast=True, keep_going=True)
    except FailedCellsError as exc:  # a claim that does not hold for this robot: an assert, nothing else
        summary = exc.summary
        assert all(error.startswith("AssertionError") for _, _, error in exc.failures), exc.failures
    robot_file = (tmp_path / "my_robot_identified.toml").resolve()
    scaling_file = (tmp_path / "my_scaling.toml").resolve()
    lines = summary.read_text().splitlines()
    provenance = next(line for line in lines if line.startswith("*06_trajectory_tracking ran with"))
    assert f"robot {robot_file}" in provenance and f"scaling {scaling_file}" in provenance
    assert "identified for this robot" in provenance and "fast mode" in provenance
    table = (tmp_path / "results_mine" / "tables" / "06_results.md").read_text()
    # the claims table's notes name the scaling the backstepping trials ran with: the user's file
    notes = next(line for line in table.splitlines() if line.startswith("Simulation: "))
    assert str(scaling_file) in notes and "data/scaling.toml" not in table


def test_a_bad_robot_variable_stops_reproduce_before_any_notebook(tmp_path, monkeypatch):
    monkeypatch.setenv(ROBOT_ENV, str(tmp_path / "nope.toml"))
    with pytest.raises(ParameterError, match=r"FISHLAB_ROBOT=.*nope.toml: no such robot file"):
        reproduce(tmp_path / "results", only=["06_"], fast=True)
