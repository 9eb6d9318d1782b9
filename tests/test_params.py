"""RobotParams / FinBeat: Table I values, derived constants, and clear errors for bad files."""

import math
import re
from pathlib import Path

import pytest

from fishlab.params import FinBeat, ParameterError, RobotParams, data_path

ROBOT_TOML = data_path("robot.toml")


def test_table1_values_and_derived(robot):
    assert robot.body_mass == 0.795
    assert robot.m1 == pytest.approx(0.89)
    assert robot.m2 == pytest.approx(0.9744)
    assert robot.J3 == pytest.approx(4.53e-4)
    assert robot.c1 == pytest.approx(0.5 * 1000 * 0.325 * 0.3870)
    assert robot.c2 == pytest.approx(0.5 * 1000 * 0.325 * 0.0808)
    assert robot.c4 == pytest.approx(8.5e-3 / 4.53e-4)
    assert robot.gamma0 == pytest.approx(math.radians(45))
    assert robot.amplitude_max == pytest.approx(math.radians(40))
    assert robot.zeta_min == pytest.approx(1 / 3.5)
    assert robot.zeta_max == 3.5
    assert robot.period == 1.0


def test_frozen(robot):
    with pytest.raises(AttributeError):
        robot.body_mass = 1.0


def test_every_entry_has_a_unit_comment():
    for line in ROBOT_TOML.read_text().splitlines():
        if "=" in line and not line.lstrip().startswith("#"):
            assert "#" in line, f"no unit comment on: {line}"


def _write(tmp_path: Path, text: str) -> Path:
    path = tmp_path / "robot.toml"
    path.write_text(text)
    return path


def _edit(tmp_path, old, new):
    text = ROBOT_TOML.read_text()
    assert re.search(old, text, flags=re.M), old
    return _write(tmp_path, re.sub(old, new, text, count=1, flags=re.M))


@pytest.mark.parametrize(
    ("old", "new", "message"),
    [
        (r"^mass = 0.795.*$", "", r"\[body\] missing key 'mass'"),
        (r"^\[water\]", "[water]\nsalinity = 35.0", r"\[water\] unknown key 'salinity'"),
        (r"^\[water\]", "[pump]\nrate = 1\n[water]", r"unknown section \[pump\]"),
        (r"^mass = 0.795", 'mass = "heavy"', r"\[body\] mass = 'heavy' has type str"),
        (r"^mass = 0.795", "mass = true", r"\[body\] mass = True has type bool"),
        (r"^mass = 0.795", "mass = -0.795", r"\[body\] mass = -0.795 must be > 0"),
        (r"^span = 0.061", "span = 0.0", r"\[fin\] span = 0.0 must be > 0"),
        (r"^fin_offset = 0.03", "fin_offset = -0.03", r"\[body\] fin_offset = -0.03 must be > 0"),
        (
            r"^amplitude_max_deg = 40.0",
            "amplitude_max_deg = 50.0",
            r"amplitude_max_deg = 50.0 exceeds the servo range",
        ),
        (r"^bias_deg = 45.0", "bias_deg = 160.0", r"amplitude_max_deg = 40.0 exceeds the servo range"),
        (r"^zeta_min = .*$", "zeta_min = 0.0", r"\[fin_beat\] zeta_min = 0.0 must be > 0"),
        (r"^zeta_max = 3.5", "zeta_max = inf", r"\[fin_beat\] zeta_max = inf must be a finite number"),
        (r"^zeta_max = 3.5", "zeta_max = 0.5", r"zeta_min = 0.2857142857142857 must satisfy"),
        (r"^added_mass_x = -0.095", "added_mass_x = 0.9", r"added_mass_x = 0.9 must be < body mass"),
    ],
)
def test_bad_file_names_file_key_and_bound(tmp_path, old, new, message):
    path = _edit(tmp_path, old, new)
    with pytest.raises(ParameterError, match=message) as info:
        RobotParams.from_toml(path)
    assert str(path) in str(info.value)


def test_missing_file_and_bad_toml(tmp_path):
    with pytest.raises(ParameterError, match="file not found"):
        RobotParams.from_toml(tmp_path / "nope.toml")
    with pytest.raises(ParameterError, match="not valid TOML"):
        RobotParams.from_toml(_write(tmp_path, "[body\nmass = 1"))


def test_with_values_revalidates(robot):
    heavier = robot.with_values(drag_coef=1.2 * robot.drag_coef)
    assert heavier.c1 == pytest.approx(1.2 * robot.c1)
    with pytest.raises(ParameterError, match="drag_coef"):
        robot.with_values(drag_coef=-1.0)


def test_with_overrides_in_file_units(robot):
    slender = robot.with_overrides({"body.added_inertia": -2.0e-3, "fin_beat.amplitude_max_deg": 30.0})
    assert slender.added_inertia == -2.0e-3
    assert slender.J3 == pytest.approx(robot.body_inertia + 2.0e-3)
    assert slender.amplitude_max == math.radians(30.0)  # _deg keys in degrees, like the file
    assert slender.drag_coef == robot.drag_coef and "body.added_inertia" in slender.source
    assert robot.with_overrides({}) is robot
    # the same value written in the file gives the same robot
    assert robot.with_overrides({"body.drag_coef": 0.3870}).with_values(source=robot.source) == robot


@pytest.mark.parametrize(
    ("overrides", "message"),
    [
        ({"added_inertia": 1.0}, r"'added_inertia': expected 'section.key'"),
        ({"hull.mass": 1.0}, r"unknown section \[hull\]"),
        ({"body.masss": 1.0}, r"\[body\] has no key 'masss'"),
        ({"body.mass": "heavy"}, r"body.mass = 'heavy' has type str, expected a number"),
        ({"body.mass": True}, r"body.mass = True has type bool"),
        ({"body.mass": -1.0}, r"\[body\] mass = -1.0 must be > 0"),
        ({"body.added_inertia": 1e-3}, r"\[body\] added_inertia = 0.001 must be < body inertia"),
        ({"fin_beat.amplitude_max_deg": 50.0}, r"amplitude_max_deg = 50.0.* exceeds the servo range"),
        ({"water.density": float("nan")}, r"\[water\] density = nan must be a finite number"),
        ({"water.density": 100.0}, r"\[water\] density = 100.0 must be >= 500 and <= 2000 kg/m\^3"),
    ],
)
def test_with_overrides_rejects_bad_entries_naming_key_and_bound(robot, overrides, message):
    with pytest.raises(ParameterError, match=message):
        robot.with_overrides(overrides)


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"period": -1.0}, "period"),
        ({"period": 0.0}, "period"),
        ({"zeta": 0.0}, "zeta"),
        ({"zeta": -2.0}, "zeta"),
        ({"zeta": float("nan")}, "zeta"),
        ({"gammaA": float("inf")}, "gammaA"),
        ({"gammaA": -0.1}, "gammaA"),
        ({"gamma0": 0.1, "gammaA": 0.2}, r"\[0, pi\]"),
    ],
)
def test_finbeat_rejects_bad_values(kwargs, message):
    base = {"gamma0": math.radians(45), "gammaA": math.radians(20), "period": 1.0, "zeta": 2.0}
    with pytest.raises(ValueError, match=message):
        FinBeat(**(base | kwargs))


def test_check_beat_bounds(robot):
    robot.check_beat(robot.beat(robot.amplitude_max, robot.zeta_max))
    with pytest.raises(ParameterError, match="exceeds amplitude_max_deg"):
        robot.check_beat(robot.beat(math.radians(41), 2.0))
    with pytest.raises(ParameterError, match="zeta"):
        robot.check_beat(robot.beat(math.radians(10), 4.0))


def test_save_writes_a_new_robot_file_in_the_same_layout(robot, tmp_path):
    mine = robot.with_values(drag_coef=0.41234567891234, body_mass=0.9, gamma0=math.radians(50.5))
    path = mine.save(tmp_path / "sub" / "my_robot.toml", header=["my robot", "built by hand"])
    back = RobotParams.from_toml(path)
    assert back.with_values(source="x") == mine.with_values(source="x")
    text = path.read_text().splitlines()
    assert text[:2] == ["# my robot", "# built by hand"] and "Table I" not in text[2]
    shipped = ROBOT_TOML.read_text().splitlines()
    body = [line for line in shipped if not line.startswith("#")]
    assert "lift_coef = 0.0808        # -      C_L" in text  # unchanged entries keep their text
    assert len(text) == len(body) + 3  # same keys and comments in the same order
    assert any(line.startswith("drag_coef = 0.41234567891234  # -") for line in text)
    assert any(line.startswith("bias_deg = 50.5 ") for line in text)
    with pytest.raises(FileExistsError):
        mine.save(path)
    assert mine.save(path, overwrite=True) == path
    with pytest.raises(ParameterError, match="shipped data folder"):
        mine.save(data_path("my_robot.toml"))
    assert not data_path("my_robot.toml").exists()
