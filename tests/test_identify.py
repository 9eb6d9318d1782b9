"""Tests of the identification (fishlab.identification: design, sessions, segments, regression,
output_error, bootstrap, identify, cli): exact recovery with exact states, the stopped-fin bias,
recovery from camera data, the sample log, segmentation and validation."""

import dataclasses
import filecmp
import math

import numpy as np
import pytest

import fishlab.sessionlog as sessionlog
from fishlab.identification.design import PARAMETERS, IdentificationDesign
from fishlab.identification.identify import identify
from fishlab.identification.regression import coasting_bias_without_fins, fit_parameters, segment_rows
from fishlab.identification.segments import segment_session
from fishlab.identification.sessions import simulate_session, write_sample
from fishlab.params import ParameterError, RobotParams, data_path
from fishlab.sessionlog import read_session
from fishlab.viz.tables import identification_markdown

ROBOT = RobotParams.paper()
FULL = IdentificationDesign.default()
DESIGN = FULL.shortened()  # the fast-mode protocol
TRUE = np.array([getattr(ROBOT, name) for name in PARAMETERS])
GRID = [
    (side, DESIGN.amplitude_max, z) for side in ("right", "left") for z in (ROBOT.zeta_min, ROBOT.zeta_max)
]


@pytest.fixture(scope="module")
def exact_session():
    return simulate_session(ROBOT, DESIGN, grid=GRID, return_truth=True)


def test_segmentation_finds_every_experiment(exact_session):
    _, data, _ = exact_session
    exps = segment_session(data, ROBOT, DESIGN)
    assert [(e.side, e.zeta) for e in exps] == [(s, z) for s, _, z in GRID]
    for e in exps:
        assert e.beats == DESIGN.settle_beats + DESIGN.average_beats
        n_turn = e.turning.stop - e.turning.start
        assert n_turn == pytest.approx((DESIGN.average_beats - 1) * 30, abs=1)
        assert data["t"][e.coast_all.start] == pytest.approx(e.t_stop, abs=1 / 30)
        assert np.all(data["gamma_AR"][e.coasting] == 0) and np.all(data["gamma_AL"][e.coasting] == 0)


def test_exact_states_recover_the_plant_exactly(exact_session):
    """The regression structure (body terms + stopped-fin load + beat-averaged fin load) is the
    plant's: with the true states and accelerations it returns Table I."""
    _, data, truth = exact_session
    rows, _ = segment_rows(data, ROBOT, DESIGN, estimates=truth)
    theta = fit_parameters(rows)
    assert np.allclose(theta, TRUE, rtol=1e-4)
    # ignoring the stopped fins' load biases the coasting regression
    with_fins, without = coasting_bias_without_fins(rows, ROBOT.normal_force_coef)
    assert np.allclose(with_fins, TRUE[:3], rtol=1e-4)
    assert without[0] > 1.05 * TRUE[0] and abs(without[2] / TRUE[2] - 1) > 0.3
    naive = fit_parameters(rows, include_fins=False)
    assert abs(naive[3] / TRUE[3] - 1) > 0.05


def test_recovery_from_camera_data():
    header, data = simulate_session(ROBOT, DESIGN, grid=GRID, rng=np.random.default_rng(7))
    design = dataclasses.replace(DESIGN, bootstrap=20)
    res = identify(data, ROBOT, design)
    est = np.array([res.estimate[k] for k in PARAMETERS])
    tol = np.array([0.05, 0.2, 0.2, 0.1])  # 4 experiments only (notebook 03: 16, tighter)
    assert np.all(np.abs(est / TRUE - 1) < tol)
    for k in PARAMETERS:
        lo, hi = res.ci[k]
        assert lo <= hi and np.isfinite(lo) and np.isfinite(hi)
    assert header["true_parameters"]["drag_coef"] == ROBOT.drag_coef
    assert "| drag_coef |" in identification_markdown(res, header["true_parameters"])


def test_sample_log_is_reproducible_and_identifiable(tmp_path, monkeypatch):
    monkeypatch.setattr(sessionlog.os, "fsync", lambda fd: None)  # speed only
    folder = write_sample(tmp_path / "sample")
    assert filecmp.cmp(folder / "log.csv", data_path("sample_session") / "log.csv", shallow=False)
    _, data = read_session(data_path("sample_session"))
    design = dataclasses.replace(DESIGN, bootstrap=10)
    res = identify(data, ROBOT, design)
    assert all(math.isfinite(v) for v in res.estimate.values())
    assert all(math.isfinite(v) for v in res.regression.values())


def test_design_validation(tmp_path):
    assert DESIGN.average_beats < FULL.average_beats and DESIGN.bootstrap < FULL.bootstrap
    assert DESIGN.shortened() == DESIGN and DESIGN.epsilon == FULL.epsilon
    text = data_path("identification.toml").read_text()
    bad = tmp_path / "identification.toml"
    bad.write_text(text.replace("zeta_count = 4", "zeta_count = 2.5"))
    with pytest.raises(ParameterError, match="zeta_count"):
        IdentificationDesign.default(bad)
    bad.write_text(text.replace("epsilon = 0.05", "epsilon = -0.05"))
    with pytest.raises(ParameterError, match="epsilon"):
        IdentificationDesign.default(bad)


def test_no_experiment_raises():
    n = 60
    data = {
        name: np.zeros(n) for name in ("X_meas", "Y_meas", "psi_meas", "gamma_AR", "gamma_AL", "beat_time")
    }
    data["t"] = np.arange(n) / 30.0
    data["zeta"] = np.ones(n)
    with pytest.raises(ValueError, match="no single-fin experiment"):
        segment_rows(data, ROBOT, DESIGN)


def test_log_without_beat_time(exact_session):
    """A live log may lack beat_time (NaN): beats are then taken to start at the first frame of
    the command, up to one frame (33 ms) late here, which costs a few percent on lambda."""
    _, data, truth = exact_session
    no_phase = dict(data, beat_time=np.full(len(data["t"]), np.nan))
    a = fit_parameters(segment_rows(data, ROBOT, DESIGN, estimates=truth)[0])
    b = fit_parameters(segment_rows(no_phase, ROBOT, DESIGN, estimates=truth)[0])
    assert np.allclose(a, TRUE, rtol=1e-4)
    assert np.all(np.isfinite(b)) and np.allclose(b, TRUE, rtol=0.05)


def test_command_line_writes_a_new_robot_file(capsys, tmp_path):
    from fishlab.identification.cli import main

    assert main([]) == 2
    out = tmp_path / "identified.toml"
    sample = str(data_path("sample_session"))
    assert main(["--session", sample, "--fast", "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    assert "| normal_force_coef |" in printed and "| true |" in printed  # the simulated log knows the truth
    robot = RobotParams.from_toml(out)
    for name in PARAMETERS:
        assert f"{name} = {getattr(robot, name):.6g} [" in out.read_text()  # provenance header
        assert getattr(robot, name) != getattr(ROBOT, name)
    table1 = {k: getattr(ROBOT, k) for k in PARAMETERS}
    assert robot.with_values(**table1, source="x") == ROBOT.with_values(source="x")  # the rest is copied
    header = out.read_text().splitlines()[:8]
    assert any("--session" in line for line in header) and any(sample in line for line in header)
    with pytest.raises(FileExistsError):
        main(["--session", sample, "--fast", "--out", str(out)])
    with pytest.raises(ParameterError, match="shipped data"):
        main(["--session", sample, "--fast", "--out", str(data_path("identified.toml"))])
    assert not data_path("identified.toml").exists()


def test_a_log_without_true_values_gets_no_true_column(tmp_path, capsys, monkeypatch):
    """A real robot's log has no true values: the table must not invent them (Table I is not the truth)."""
    monkeypatch.setattr(sessionlog.os, "fsync", lambda fd: None)  # speed only
    from fishlab.identification.cli import main

    header, data = read_session(data_path("sample_session"))
    for key in ("true_parameters", "design", "format", "columns", "units"):
        header.pop(key, None)
    with sessionlog.SessionLog.create(tmp_path / "real", header) as log:
        for i in range(len(data["t"])):
            log.append({name: data[name][i] for name in data})
    assert main(["--session", str(tmp_path / "real"), "--fast"]) == 0
    printed = capsys.readouterr().out
    assert "| true |" not in printed and "stage-2 error" not in printed and "no true values" in printed
