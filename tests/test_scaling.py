"""Scaling functions (eq. 10): steady-state solver, regression, file, IdentifiedScaling."""

import functools
import hashlib
import math
import re
import tomllib

import numpy as np
import pytest

from fishlab import scaling as sc
from fishlab.fins import averaged_fin_forces_array
from fishlab.model import BeatPair, fin_inputs, simulate_averaged
from fishlab.params import DATA_DIR, ParameterError, RobotParams
from fishlab.viz.tables import fit_table_markdown


class ConstantScaling:
    """A known, pattern-independent scaling (the synthetic "truth")."""

    def __init__(self, k):
        self.k = tuple(float(v) for v in k)

    def factors(self, beat, side):
        return self.k


def _single(robot, amp_deg, zeta):
    return BeatPair(robot.beat(math.radians(amp_deg), zeta), robot.beat(0.0, 1.0))


# --- file ------------------------------------------------------------------------------------------
def test_committed_file_loads_and_matches_robot_file():
    scaling = sc.load_scaling()
    assert scaling.source == str(sc.SCALING_FILE)
    assert scaling.gamma0 == pytest.approx(math.radians(45.0))
    assert np.array(scaling.coefficients).shape == (3, len(sc.FEATURES))
    # the provenance names the robot file the scaling was identified for; stale if it changed
    text = sc.SCALING_FILE.read_text()
    sha = re.search(r'robot_sha256 = "([0-9a-f]+)"', text).group(1)
    assert sha == hashlib.sha256((DATA_DIR / "robot.toml").read_bytes()).hexdigest()
    assert sc.default_scaling() is sc.default_scaling()
    assert sc.default_scaling() == scaling


def _broken(tmp_path, old, new):
    text = sc.SCALING_FILE.read_text()
    assert old in text
    path = tmp_path / "scaling.toml"
    path.write_text(text.replace(old, new, 1))
    return path


@pytest.mark.parametrize(
    ("old", "new", "message"),
    [
        ("[validity]", "[validty]", r"unknown section \[validty\]"),
        ("zeta_max = 3.5\n", "zeta_max = 3.5\nzeta_mid = 1.0\n", r"\[validity\] unknown key 'zeta_mid'"),
        ("period = 1.0\n", "", r"\[validity\] missing key 'period'"),
        ("period = 1.0\n", 'period = "1 s"\n', r"\[validity\] period .* expected a number"),
        ("period = 1.0\n", "period = -1.0\n", r"\[validity\] period"),
        ('features = ["1", "x"', 'features = ["x", "1"', r"\[model\] features"),
        ("K_m = [", "K_m = [nan, ", r"\[coefficients\] K_m"),
        ("K_fy = [", "K_fy = [1.0, ", r"\[coefficients\] K_fy must be 8"),
        ("zeta_min = 0.2857142857142857", "zeta_min = 1.5", r"zeta_min < 1 < zeta_max"),
    ],
)
def test_bad_file_raises_parameter_error_naming_file_and_key(tmp_path, old, new, message):
    path = _broken(tmp_path, old, new)
    with pytest.raises(ParameterError, match=message) as info:
        sc.load_scaling(path)
    assert str(path) in str(info.value)


def test_missing_and_invalid_toml(tmp_path):
    with pytest.raises(ParameterError, match="file not found"):
        sc.load_scaling(tmp_path / "nope.toml")
    bad = tmp_path / "bad.toml"
    bad.write_text("[provenance\n")
    with pytest.raises(ParameterError, match="not valid TOML"):
        sc.load_scaling(bad)


# --- IdentifiedScaling -----------------------------------------------------------------------------
def test_factors_finite_over_the_bounds_box_and_symmetric(robot):
    scaling = sc.default_scaling()
    for gA in np.linspace(0.0, robot.amplitude_max, 17):
        for zeta in np.geomspace(robot.zeta_min, robot.zeta_max, 25):
            beat = robot.beat(float(gA), float(zeta))
            right = scaling.factors(beat, "right")
            assert all(math.isfinite(k) for k in right)
            assert scaling.factors(beat, "left") == right
            np.testing.assert_allclose(right, scaling.values(float(gA), float(zeta)), rtol=1e-12, atol=1e-14)
    grid = scaling.values(np.linspace(0, robot.amplitude_max, 50)[:, None], np.geomspace(0.2857, 3.5, 60))
    assert grid.shape == (3, 50, 60) and np.all(np.isfinite(grid))


def test_factors_reject_patterns_outside_the_identified_box(robot):
    scaling = sc.default_scaling()
    with pytest.raises(ValueError, match="gamma0"):
        scaling.factors(sc.robot_at_bias(robot, math.radians(30)).beat(0.2, 2.0), "right")
    with pytest.raises(ValueError, match="zeta"):
        scaling.factors(robot.beat(0.2, 4.0), "right")
    with pytest.raises(ValueError, match="gammaA"):
        scaling.factors(robot.beat(math.radians(41), 2.0), "right")
    with pytest.raises(ValueError, match="side"):
        scaling.factors(robot.beat(0.2, 2.0), "up")
    with pytest.raises(ParameterError, match="coefficients"):
        sc.IdentifiedScaling(((1.0,),) * 3, 0.7, 1.0, 0.7, 0.3, 3.5)


# --- steady states and point values ----------------------------------------------------------------
def test_steady_state_solver_recovers_a_known_scaling(robot):
    known = (0.7, 1.3, 0.4)
    model = functools.partial(simulate_averaged, scaling=ConstantScaling(known))
    pair = _single(robot, 30.0, 2.5)
    steady = sc.steady_state(robot, pair, model, tol=1e-10)
    assert steady.change < 1e-10 and steady.beats > 3
    point = sc.point_factors(robot, pair, steady.velocity)
    np.testing.assert_allclose(point.as_tuple(), known, rtol=1e-5)
    # symmetric two-fin run: only K_fx is excited
    both = BeatPair(pair.right, pair.right)
    steady = sc.steady_state(robot, both, model, tol=1e-10)
    point = sc.point_factors(robot, both, steady.velocity)
    assert point.K_fx == pytest.approx(known[0], rel=1e-5)
    assert point.K_fy is None and point.K_m is None
    with pytest.raises(ValueError, match="different patterns"):
        sc.point_factors(robot, BeatPair(pair.right, robot.beat(0.1, 2.5)), steady.velocity)


def test_steady_state_is_the_averaged_equilibrium(robot):
    scaling = sc.default_scaling()
    pair = BeatPair(robot.beat(0.5, 3.0), robot.beat(0.2, 3.0))
    march = sc.steady_state(robot, pair, functools.partial(simulate_averaged, scaling=scaling), tol=1e-11,
                            max_beats=3000)  # fmt: skip
    root = sc.averaged_equilibrium(robot, pair, scaling)
    np.testing.assert_allclose(march.velocity, root, atol=1e-7)


def test_steady_state_errors(robot):
    pair = _single(robot, 30.0, 2.5)
    with pytest.raises(RuntimeError, match="no periodic steady state"):
        sc.steady_state(robot, pair, max_beats=2)
    with pytest.raises(ValueError):
        sc.steady_state(robot, pair, tol=0.0)
    with pytest.raises(ValueError):
        sc.steady_state(robot, "pair")
    with pytest.raises(ValueError):
        sc.ScalingGrid((0.3,), (1.0,), (0.0,))
    with pytest.raises(ValueError):
        sc.ScalingGrid((0.0,), (2.0,), (0.0,))


def test_plant_steady_state_is_periodic_and_deterministic(robot):
    pair = _single(robot, 25.0, 0.5)
    a = sc.steady_state(robot, pair)
    b = sc.steady_state(robot, pair)
    assert a.change < 1e-7
    np.testing.assert_array_equal(a.velocity, b.velocity)
    assert a.velocity[0] < 0  # zeta < 1 swims backward


# --- regression ------------------------------------------------------------------------------------
def test_fit_recovers_known_polynomial_coefficients(robot):
    rng = np.random.default_rng(3)
    coef = np.array([[0.3, -0.2, 0.1, 0.05, 0.4, -0.1, -0.1, -0.2],
                     [0.3, -0.3, 0.2, 0.02, 0.3, 0.01, 0.1, -0.2],
                     [0.05, -0.1, 0.1, 0.0, 0.05, 0.0, -0.05, 0.0]])  # fmt: skip
    coef = coef + 0.01 * rng.standard_normal(coef.shape)
    truth = sc.IdentifiedScaling.from_coefficients(coef, robot)
    grid = sc.default_grid(robot, coarse=True)
    runs = []
    for pair in grid.pairs(robot):
        v = sc.averaged_equilibrium(robot, pair, truth)
        runs.append(sc.ScalingRun(pair, sc.SteadyState(v, v, 1, 0.0)))
    fit = sc.fit_scaling(runs, robot)
    np.testing.assert_allclose(fit.coefficients, coef, atol=1e-8)
    stats = sc.evaluate_fit(runs, robot, fit.scaling(robot))
    assert stats["K_fx_r2"] > 1 - 1e-9 and stats["K_m_r2"] > 1 - 1e-9
    assert stats["speed_nrmse"] < 1e-6 and stats["omega_nrmse"] < 1e-6
    # the inputs of the fitted model equal the truth's, fin by fin
    pair = grid.pairs(robot)[5]
    np.testing.assert_allclose(fin_inputs(pair, robot, fit.scaling(robot)), fin_inputs(pair, robot, truth))


def test_regeneration_reproduces_the_committed_file(robot, tmp_path):
    """``python -m fishlab.scaling --write`` is deterministic: same numbers as the committed file."""
    sc.write_scaling(tmp_path / "fresh.toml", robot)
    with (tmp_path / "fresh.toml").open("rb") as fh:
        fresh = tomllib.load(fh)
    with sc.SCALING_FILE.open("rb") as fh:
        committed = tomllib.load(fh)
    for doc in (fresh, committed):
        del doc["provenance"]["generated"], doc["provenance"]["commit"]

    def same(a, b, where):
        if isinstance(a, dict):
            assert a.keys() == b.keys(), where
            for key in a:
                same(a[key], b[key], f"{where}.{key}")
        elif isinstance(a, list):
            assert len(a) == len(b), where
            for i, (x, y) in enumerate(zip(a, b, strict=True)):
                same(x, y, f"{where}[{i}]")
        elif isinstance(a, float):
            assert a == pytest.approx(b, rel=1e-9, abs=1e-12), where
        else:
            assert a == b, where

    same(fresh, committed, "scaling.toml")
    np.testing.assert_allclose(
        sc.load_scaling(tmp_path / "fresh.toml").coefficients,
        sc.load_scaling().coefficients,
        rtol=1e-9,
        atol=1e-12,
    )


def test_coarse_grid_agrees_with_committed_scaling(robot):
    fit, runs = sc.identify_scaling(robot, sc.default_grid(robot, coarse=True))
    assert len(runs) == 72
    coarse, committed = fit.scaling(robot), sc.default_scaling()
    gA = np.linspace(0.25, 1.0, 7)[:, None] * robot.amplitude_max
    zeta = np.geomspace(robot.zeta_min, robot.zeta_max, 9)
    force = np.abs(np.array(averaged_fin_forces_array(robot.gamma0, gA, robot.period, zeta, robot)))
    diff = np.abs(coarse.values(gA, zeta) - committed.values(gA, zeta)) * force
    assert np.all(diff.max(axis=(1, 2)) < 0.1 * force.max(axis=(1, 2)))


def test_identified_model_beats_unit_scaling_on_a_held_out_pattern(robot):
    pair = sc.validation_pairs(robot)[4]
    cmp = sc.compare_trajectories(robot, pair, sc.default_scaling(), duration=20.0)
    assert cmp.ratio < 0.5
    assert cmp.error_unit[0] == 0.0 and cmp.error_identified[0] == 0.0
    with pytest.raises(ValueError):
        sc.compare_trajectories(robot, pair, sc.default_scaling(), duration=2.5)


def test_robot_at_bias_limits_amplitude(robot):
    r30 = sc.robot_at_bias(robot, math.radians(30))
    assert r30.amplitude_max == pytest.approx(math.radians(30))
    assert sc.robot_at_bias(robot, math.radians(60)).amplitude_max == pytest.approx(robot.amplitude_max)
    assert isinstance(r30, RobotParams)


def test_point_values_and_table(robot):
    grid = sc.ScalingGrid((math.radians(30),), (0.5, 2.0), (0.0, 0.5, 1.0))
    runs = [sc.ScalingRun(p, sc.plant_steady_state(robot, p)) for p in grid.pairs(robot)]
    pts = sc.point_values(runs, robot)
    assert len(pts["zeta"]) == 4  # the unequal runs have no point value
    sym = pts["symmetric"]
    assert np.all(np.isfinite(pts["K"][~sym])) and np.all(np.isnan(pts["K"][sym][:, 1:]))
    assert np.all(np.isfinite(pts["K"][sym][:, 0]))
    stats = sc.evaluate_fit(runs, robot, sc.default_scaling())
    table = fit_table_markdown({"a": stats, "b": stats})
    assert table.count("\n") == 2 + 10 and "| K_m_r2 |" in table and "| n_runs | 6 | 6 |" in table
    unequal = [r for r in runs if r.kind == "unequal"]
    with pytest.raises(ValueError):
        sc.point_values(unequal, robot)
    only_unequal = sc.evaluate_fit(unequal, robot, sc.default_scaling())
    assert "K_fx_rms" not in only_unequal and all(math.isfinite(v) for v in only_unequal.values())
    assert "| K_fx_rms | n/a |" in fit_table_markdown({"u": only_unequal})


def test_plant_is_mirror_symmetric_so_left_fin_shares_k(robot):
    beat = robot.beat(math.radians(25), 2.0)
    still = robot.beat(0.0, 1.0)
    right = sc.steady_state(robot, BeatPair(beat, still)).velocity
    left = sc.steady_state(robot, BeatPair(still, beat)).velocity
    np.testing.assert_allclose(left, right * np.array([1.0, -1.0, -1.0]), rtol=1e-6, atol=1e-12)
    k = sc.default_scaling()
    assert k.factors(beat, "left") == k.factors(beat, "right")


def test_with_unit_replaces_components_by_one(robot):
    k = sc.default_scaling()
    mixed = k.with_unit("K_m")
    assert isinstance(mixed, sc.IdentifiedScaling) and mixed.source.endswith("with K_m = 1")
    for beat in (robot.beat(0.3, 2.0), robot.beat(0.6, 0.4)):
        full, part = k.factors(beat, "right"), mixed.factors(beat, "right")
        assert part[2] == 1.0 and part[:2] == full[:2]
    assert k.with_unit("K_fx", "K_fy", "K_m").factors(robot.beat(0.2, 3.0), "left") == (1.0, 1.0, 1.0)
    with pytest.raises(ValueError, match="components"):
        k.with_unit("K_z")
    with pytest.raises(ValueError, match="components"):
        k.with_unit()


# --- your own robot: python -m fishlab.scaling --robot FILE --out FILE ------------------------------
def _own_robot(tmp_path):
    text = (DATA_DIR / "robot.toml").read_text()
    assert "span = 0.061 " in text
    path = tmp_path / "my_robot.toml"
    path.write_text(text.replace("span = 0.061 ", "span = 0.065 "))
    return path


def test_cli_identifies_your_own_robot(tmp_path, capsys):
    from fishlab.scaling.cli import main

    shipped = {p: p.read_bytes() for p in DATA_DIR.glob("scaling*.toml")}
    robot_file, out = _own_robot(tmp_path), tmp_path / "out" / "my_scaling.toml"
    out.parent.mkdir()
    assert main(["--write", "--robot", str(robot_file), "--out", str(out), "--quick"]) == 0
    assert {p: p.read_bytes() for p in DATA_DIR.glob("scaling*.toml")} == shipped  # never touched
    mine = sc.load_scaling(out)
    with out.open("rb") as fh:
        doc = tomllib.load(fh)
    assert doc["provenance"]["robot_file"] == str(robot_file)
    assert doc["provenance"]["robot_sha256"] == hashlib.sha256(robot_file.read_bytes()).hexdigest()
    assert "--robot" in doc["provenance"]["command"] and "--quick" in doc["provenance"]["command"]
    assert doc["grid"]["runs"] == 72 and doc["statistics_heldout"]["n_runs"] == 36
    # a different fin: different scaling, from the same method
    assert not np.allclose(mine.coefficients, sc.load_scaling().coefficients, atol=1e-6)
    robot = RobotParams.from_toml(robot_file)
    expected = sc.identify_scaling(robot, sc.default_grid(robot, coarse=True))[0].coefficients
    np.testing.assert_allclose(mine.coefficients, expected, rtol=1e-12, atol=1e-14)
    capsys.readouterr()
    assert main(["--check", "--robot", str(robot_file), "--out", str(out), "--quick"]) == 0


@pytest.mark.parametrize(
    "args",
    [
        ["--write", "--robot", "ROBOT"],  # no --out: would write the shipped file
        ["--write", "--robot", "ROBOT", "--out", str(DATA_DIR / "scaling.toml")],
        ["--write", "--out", str(DATA_DIR / "scaling_mine.toml")],  # anywhere in the data folder
        ["--write", "--quick"],  # a coarse shipped file
        ["--write", "--robot", "MISSING", "--out", "OUT"],
    ],
)
def test_cli_never_overwrites_the_shipped_files(tmp_path, args, capsys):
    from fishlab.scaling.cli import main

    shipped = {p: p.read_bytes() for p in DATA_DIR.glob("scaling*.toml")}
    robot_file = _own_robot(tmp_path)
    subst = {"ROBOT": str(robot_file), "MISSING": str(tmp_path / "nope.toml"),
             "OUT": str(tmp_path / "o.toml")}  # fmt: skip
    with pytest.raises(SystemExit) as info:
        main([subst.get(a, a) for a in args])
    assert info.value.code == 2
    assert {p: p.read_bytes() for p in DATA_DIR.glob("scaling*.toml")} == shipped
    with pytest.raises(ValueError, match="data folder"):
        sc.write_scaling(DATA_DIR / "scaling.toml", RobotParams.from_toml(robot_file), quick=True)
    with pytest.raises(ValueError, match="give a path"):
        sc.write_scaling(None, RobotParams.from_toml(robot_file), quick=True)


def test_controller_scaling_keeps_only_validated_functions(tmp_path):
    # Table I's file: K_m fails its held-out validation (R^2 ~ 0.02), K_fx and K_fy pass
    r2 = sc.heldout_r2()
    assert r2["K_m"] < 0.5 <= min(r2["K_fx"], r2["K_fy"])
    used = sc.controller_scaling()
    fitted = sc.default_scaling()
    assert used.coefficients[:2] == fitted.coefficients[:2]
    assert used.coefficients[2] == (1.0,) + (0.0,) * (len(sc.FEATURES) - 1)
    assert used.source.endswith("with K_m = 1")
    # bound 0 keeps every function; bound 1 replaces every one
    assert sc.controller_scaling(min_heldout_r2=0.0).coefficients == fitted.coefficients
    assert all(row[0] == 1.0 and not any(row[1:])
               for row in sc.controller_scaling(min_heldout_r2=1.0).coefficients)
    # the variant's three functions all pass
    variant = sc.variant_scaling_file("slender_body_yaw")
    assert sc.controller_scaling(variant).coefficients == sc.load_scaling(variant).coefficients
    # the rule reads the file it is given: lower K_fy's held-out R^2 in a copy
    text = sc.SCALING_FILE.read_text()
    copy = tmp_path / "scaling.toml"
    copy.write_text(re.sub(r"(\[statistics_heldout\][^\[]*?K_fy_r2 = )[0-9.e-]+", r"\g<1>0.1", text))
    assert sc.controller_scaling(copy).source.endswith("with K_fy, K_m = 1")
    with pytest.raises(ValueError, match="min_heldout_r2"):
        sc.controller_scaling(min_heldout_r2=1.5)


def test_controller_scaling_bound_is_validated(tmp_path):
    from fishlab.settings import ExperimentConfig

    text = (DATA_DIR / "experiment.toml").read_text()
    bad = tmp_path / "experiment.toml"
    bad.write_text(text.replace("min_heldout_r2 = 0.5", "min_heldout_r2 = 2.0"))
    with pytest.raises(ParameterError, match=r"controller_scaling.*min_heldout_r2"):
        ExperimentConfig.from_toml(bad)
