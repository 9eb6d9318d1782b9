"""The slender-body yaw variant (RobotParams.with_slender_body_yaw_inertia), its scaling file and
the yaw-authority helpers of fishlab.yaw (notebook 08)."""

import dataclasses
import math
import tomllib

import pytest

from fishlab import scaling as sc
from fishlab.params import RobotParams


# --- the variant ---------------------------------------------------------------------------------
def test_slender_body_yaw_inertia_value_and_only_that_field_changes(robot):
    variant = robot.with_slender_body_yaw_inertia()
    L, H, rho = robot.body_length, robot.body_height, robot.water_density
    expected = -rho * math.pi * H**2 * L**3 / 120
    assert variant.added_inertia == pytest.approx(expected, rel=1e-15)
    assert variant.added_inertia == pytest.approx(-2.032e-3, rel=1e-3)  # Table I's L = 0.198 m, H = 0.1 m
    assert variant.J3 == pytest.approx(robot.body_inertia - expected, rel=1e-15)
    assert 5.0 < variant.J3 / robot.J3 < 6.0
    changed = [f.name for f in dataclasses.fields(RobotParams)
               if getattr(variant, f.name) != getattr(robot, f.name)]  # fmt: skip
    assert changed == ["added_inertia"]
    assert isinstance(variant, RobotParams) and variant is not robot


def test_slender_body_yaw_inertia_follows_length_and_height(robot):
    longer = robot.with_values(body_length=2 * robot.body_length).with_slender_body_yaw_inertia()
    taller = robot.with_values(body_height=2 * robot.body_height).with_slender_body_yaw_inertia()
    base = robot.with_slender_body_yaw_inertia().added_inertia
    assert longer.added_inertia == pytest.approx(8 * base)
    assert taller.added_inertia == pytest.approx(4 * base)


# --- the variant's scaling file -------------------------------------------------------------------
def test_variant_scaling_file_loads_and_names_the_variant(robot):
    path = sc.variant_scaling_file("slender_body_yaw")
    assert path.name == "scaling_slender_body_yaw.toml"
    assert sc.variant_scaling_file(None) == sc.SCALING_FILE
    scaling = sc.load_scaling(path)
    assert scaling.source == str(path)
    assert scaling != sc.default_scaling()
    with path.open("rb") as fh:
        prov = tomllib.load(fh)["provenance"]
    assert prov["command"] == "python -m fishlab.scaling --write --variant slender_body_yaw"
    assert "slender_body_yaw" in prov["method"] and "beyond the paper" in prov["method"]
    assert "slender_body_yaw" in path.read_text().splitlines()[1]
    # the default scaling is still Table I's
    assert "--variant" not in sc.SCALING_FILE.read_text()


def test_variant_robot_and_errors(robot):
    assert sc.variant_robot("slender_body_yaw", robot) == robot.with_slender_body_yaw_inertia()
    assert sc.variant_robot("slender_body_yaw") == RobotParams.paper().with_slender_body_yaw_inertia()
    with pytest.raises(ValueError, match="unknown robot variant"):
        sc.variant_robot("heavy")
    with pytest.raises(ValueError, match="unknown robot variant"):
        sc.variant_scaling_file("heavy")
