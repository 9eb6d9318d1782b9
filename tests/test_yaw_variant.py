"""The slender-body yaw variant (RobotParams.with_slender_body_yaw_inertia), its scaling file and
the yaw-authority helpers of fishlab.experiment.yaw (notebook 08)."""

import dataclasses
import hashlib
import math
import tomllib

import numpy as np
import pytest

from fishlab import scaling as sc
from fishlab.experiment import yaw
from fishlab.model import BeatPair
from fishlab.params import DATA_DIR, ParameterError, RobotParams
from fishlab.viz import tables
from fishlab.viz.yaw import plot_comparison_trials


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


# --- fishlab.experiment.yaw ------------------------------------------------------------
@pytest.fixture(scope="module")
def turning(robot):
    return BeatPair.single(robot, math.radians(30), 3.0)


def test_robot_with_j3(robot):
    assert yaw.robot_with_j3(robot, 3.0).J3 == pytest.approx(3.0 * robot.J3)
    assert yaw.robot_with_j3(robot, 3.0).body_inertia == robot.body_inertia
    for bad in (0.0, -1.0, math.nan, math.inf):
        with pytest.raises(ValueError, match="multiplier"):
            yaw.robot_with_j3(robot, bad)


def test_beat_yaw_statistics_on_a_known_signal():
    t = np.linspace(0.0, 1.0, 2001)
    gdot = np.sin(2 * np.pi * t)
    b = yaw.BeatYaw(t, 0.3 * gdot, gdot, J3=1e-3, moment_coef=1e-2)
    assert b.rate_gain == pytest.approx(0.3, rel=1e-9)
    assert b.rate_correlation == pytest.approx(1.0, rel=1e-9)
    assert abs(b.mean_omega) < 1e-12
    assert b.rms_omega == pytest.approx(0.3 / math.sqrt(2), rel=1e-6)
    assert b.damping_time_constant == pytest.approx(1e-3 / (2e-2 * b.rms_omega))
    shifted = yaw.BeatYaw(t, 0.3 * np.cos(2 * np.pi * t), gdot, J3=1e-3, moment_coef=1e-2)
    assert abs(shifted.rate_correlation) < 1e-6


def test_within_beat_yaw_table_i_wags_without_turning_variant_turns(robot, turning):
    table = yaw.within_beat_yaw(robot, turning)
    slender = yaw.within_beat_yaw(robot.with_slender_body_yaw_inertia(), turning)
    assert table.t[0] == 0.0 and table.t[-1] == pytest.approx(robot.period)
    assert abs(table.mean_omega) < 0.05 * table.rms_omega  # wags (rms 0.4 rad/s) but hardly turns
    assert table.rate_correlation > 0.85 > slender.rate_correlation
    assert slender.mean_omega > 0.1
    assert table.damping_time_constant < turning.right.power_time < slender.damping_time_constant


def test_yaw_ratio_sweep(robot, turning):
    sweep = yaw.yaw_ratio_sweep(robot, turning, [1.0, 5.0, 20.0])
    np.testing.assert_allclose(sweep.J3, robot.J3 * np.array([1.0, 5.0, 20.0]))
    # J3 cancels in the averaged model's equilibrium (eq. 10 with K = 1)
    np.testing.assert_allclose(sweep.averaged_omega, sweep.averaged_omega[0], rtol=1e-9)
    assert np.all(np.diff(sweep.ratio) > 0) and abs(sweep.ratio[0]) < 0.1 and sweep.ratio[-1] > 0.9
    with pytest.raises(ValueError, match="does not turn"):
        yaw.yaw_ratio_sweep(robot, BeatPair(turning.right, turning.right), [1.0])
    with pytest.raises(ValueError, match="non-empty"):
        yaw.yaw_ratio_sweep(robot, turning, [])


def test_scaling_statistics(tmp_path):
    stats = yaw.scaling_statistics(sc.variant_scaling_file("slender_body_yaw"))
    assert set(stats) == {"train", "heldout"}
    assert stats["heldout"]["n_runs"] == 288 and 0.0 < stats["train"]["K_m_r2"] <= 1.0
    bad = tmp_path / "bad.toml"
    bad.write_text(sc.SCALING_FILE.read_text().replace("[validity]", "[validty]"))
    with pytest.raises(ParameterError, match="validty"):
        yaw.scaling_statistics(bad)


def test_variant_comparison_rows_and_table(robot):
    variant = robot.with_slender_body_yaw_inertia()
    scaling = sc.load_scaling(sc.variant_scaling_file("slender_body_yaw"))
    exps = yaw.variant_comparison(variant, scaling, trials=1, duration=6.0)
    rows = yaw.comparison_rows(exps)
    assert [(r["controller"], r["scaling"]) for r in rows] == [
        ("backstepping", "identified (variant)"), ("pid", "-"), ("backstepping", "K = 1")]  # fmt: skip
    assert exps["unit"].trials["backstepping"][0].info["plant_robot"] == variant
    assert all(r["trials"] == 1 and math.isfinite(r["position_error_m"]) for r in rows)
    table = tables.comparison_markdown(rows, "short")
    assert table.startswith("### short") and table.count("\n| backstepping |") == 2
    with pytest.raises(ValueError, match="no trial"):
        plot_comparison_trials({})


def test_variant_file_is_current(robot, tmp_path):
    """The committed variant file matches a fresh ``--write --variant slender_body_yaw`` (not stale)."""
    path = sc.variant_scaling_file("slender_body_yaw")
    with path.open("rb") as fh:
        committed = tomllib.load(fh)
    assert committed["provenance"]["robot_sha256"] == hashlib.sha256(
        (DATA_DIR / "robot.toml").read_bytes()).hexdigest()  # fmt: skip
    sc.write_scaling(tmp_path / "fresh.toml", robot, variant="slender_body_yaw")
    with (tmp_path / "fresh.toml").open("rb") as fh:
        fresh = tomllib.load(fh)
    for doc in (fresh, committed):
        del doc["provenance"]["generated"], doc["provenance"]["commit"]
    assert fresh["provenance"] == committed["provenance"]
    np.testing.assert_allclose(
        sc.load_scaling(tmp_path / "fresh.toml").coefficients, sc.load_scaling(path).coefficients,
        rtol=1e-9, atol=1e-12,
    )  # fmt: skip
    for section in ("statistics_train", "statistics_heldout"):
        for key, value in committed[section].items():
            assert fresh[section][key] == pytest.approx(value, rel=1e-5), (section, key)
