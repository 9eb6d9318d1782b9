"""Tests of fishlab.identification.observer: convergence on known signals, unwrapping, gaps, noise/lag."""

import math
from pathlib import Path

import numpy as np
import pytest

from fishlab.angles import wrap_angle
from fishlab.identification.observer import (
    CameraModel,
    ObserverParams,
    PoseObserver,
    estimate_states,
)
from fishlab.params import ParameterError


def _signal(t):
    """Inertial pose with curved path and several full turns of heading."""
    X = 0.3 * np.sin(0.5 * t) + 0.02 * t
    Y = 0.1 * t + 0.01 * t**2
    psi = 0.8 * t + 0.2 * np.sin(1.3 * t)
    Xd = 0.15 * np.cos(0.5 * t) + 0.02
    Yd = 0.1 + 0.02 * t
    wz = 0.8 + 0.26 * np.cos(1.3 * t)
    vx = np.cos(psi) * Xd + np.sin(psi) * Yd
    vy = -np.sin(psi) * Xd + np.cos(psi) * Yd
    return np.column_stack([X, Y, psi]), np.column_stack([vx, vy, wz])


@pytest.mark.parametrize("extended", [False, True])
def test_converges_on_known_signal_with_wrapped_heading(extended):
    t = np.arange(0.0, 12.0, 1.0 / 30.0)
    pose, vel = _signal(t)
    meas = pose.copy()
    meas[:, 2] = wrap_angle(meas[:, 2])
    obs = PoseObserver(epsilon=0.05, extended=extended)
    obs.reset(t[0], meas[0])
    errs = []
    for k in range(1, len(t)):
        est = obs.update(t[k], meas[k])
        assert np.all(np.isfinite(est.state()))
        if t[k] > 2.0:
            errs.append(np.concatenate([est.pose - pose[k], est.velocity_body - vel[k]]))
    errs = np.abs(np.array(errs)).max(axis=0)
    assert errs[2] < 1e-3  # heading unwrapped through ~1.5 turns
    assert errs[0] < 1e-3 and errs[1] < 1e-3
    tol = 2e-3 if extended else 2e-2
    assert np.all(errs[3:5] < tol) and errs[5] < 5 * tol
    assert obs.state().shape == (6,)


def test_extended_is_exact_for_constant_acceleration():
    t = np.arange(0.0, 5.0, 1.0 / 30.0)
    ax, ay = 0.03, -0.01
    pose = np.column_stack([0.5 * ax * t**2, 0.2 * t + 0.5 * ay * t**2, np.full_like(t, 0.3)])
    est = estimate_states(t, pose, epsilon=0.05, extended=True)
    c, s = math.cos(0.3), math.sin(0.3)
    acc_body = np.array([c * ax + s * ay, -s * ax + c * ay, 0.0])
    late = t > 2.0
    # exact up to the first-order hold between samples (0.1 % at 30 Hz)
    assert np.allclose(est.acceleration_body[late], acc_body, rtol=0, atol=3e-3 * np.abs(acc_body).max())
    assert np.allclose(est.velocity_body[late, 2], 0.0, atol=1e-9)


def test_no_nan_on_first_samples_and_gaps():
    obs = PoseObserver(extended=True)
    first = obs.update(0.0, None)  # nothing seen yet
    assert not first.valid and np.all(np.isfinite(first.pose))
    obs.update(0.1, (0.1, 0.2, 3.1))
    for k in range(2, 40):  # 1.3 s without markers
        est = obs.update(0.1 * k, None if k < 30 else (0.1, 0.2 + 0.01 * k, -3.1))
        assert np.all(np.isfinite(est.state())) and np.all(np.isfinite(est.acceleration_body))
        if 8 <= k < 30:
            assert not est.valid  # last pose older than max_gap
    est = obs.update(4.0, (0.1, 0.6, 3.0))
    assert np.all(np.isfinite(est.state()))
    # a NaN pose counts as missing
    assert not obs.update(4.1, (np.nan, np.nan, np.nan)).measured


def test_batch_with_missing_frames_and_two_sided_reduces_lag():
    t = np.arange(0.0, 10.0, 1.0 / 30.0)
    pose, vel = _signal(t)
    meas = pose.copy()
    meas[50:60] = np.nan
    one = estimate_states(t, meas, epsilon=0.15, extended=False)
    two = estimate_states(t, meas, epsilon=0.15, extended=False, two_sided=True)
    assert np.all(np.isfinite(one.state)) and np.all(np.isfinite(two.state))
    mid = (t > 3.0) & (t < 8.0)
    e1 = np.abs(one.velocity_body[mid] - vel[mid]).max()
    e2 = np.abs(two.velocity_body[mid] - vel[mid]).max()
    assert e2 < 0.5 * e1


def test_noise_lag_trade_off_is_monotone():
    """Smaller epsilon: less lag on a clean ramp, more noise on a noisy constant pose."""
    rng = np.random.default_rng(0)
    t = np.arange(0.0, 20.0, 1.0 / 30.0)
    noisy = np.column_stack(
        [rng.normal(0, 4e-4, len(t)), rng.normal(0, 4e-4, len(t)), rng.normal(0, 6e-3, len(t))]
    )
    ramp = np.column_stack([0.02 * t**2 / 2, np.zeros_like(t), np.zeros_like(t)])
    noise, lag = [], []
    for eps in (0.05, 0.1, 0.2):
        n = estimate_states(t, noisy, epsilon=eps, extended=False)
        noise.append(np.std(n.velocity_body[t > 3.0, 0]))
        r = estimate_states(t, ramp, epsilon=eps, extended=False)
        lag.append(abs(r.velocity_body[-1, 0] - 0.02 * t[-1]))
    assert noise[0] > noise[1] > noise[2]
    assert lag[0] < lag[1] < lag[2]


def test_bad_input_raises():
    with pytest.raises(ValueError):
        PoseObserver(epsilon=0.0)
    obs = PoseObserver()
    obs.reset(1.0, (0, 0, 0))
    with pytest.raises(ValueError):
        obs.update(0.5, (0, 0, 0))
    with pytest.raises(ValueError):
        obs.update(2.0, (0, 0))
    with pytest.raises(ValueError):
        obs.reset(0.0, (np.inf, 0, 0))
    with pytest.raises(ValueError):
        estimate_states([0, 1, 1], np.zeros((3, 3)))
    with pytest.raises(ValueError):
        estimate_states([0, 1], np.full((2, 3), np.nan))
    with pytest.raises(ValueError):
        PoseObserver().state()


def test_camera_model_noise_statistics():
    cam = CameraModel.default()
    assert cam.metres_per_px == pytest.approx(2.3 / 1280)
    n = 20000
    states = np.zeros((n, 6))
    states[:, 2] = 3.1  # near the wrap
    poses = cam.measure(np.arange(n) / 30.0, states, np.random.default_rng(3))
    ok = ~np.isnan(poses[:, 0])
    assert abs(1 - ok.mean() - cam.dropout_probability) < 0.005
    assert np.std(poses[ok, 0]) == pytest.approx(cam.position_noise, rel=0.05)
    assert np.all(poses[ok, 2] >= -math.pi) and np.all(poses[ok, 2] < math.pi)
    dpsi = wrap_angle(poses[ok, 2] - 3.1)
    assert np.std(dpsi) == pytest.approx(cam.heading_noise, rel=0.05)


def test_parameter_file_validation(tmp_path):
    p = ObserverParams.default()
    assert p.epsilon > 0 and p.epsilon_extended > 0
    bad = tmp_path / "observer.toml"
    text = Path(p.source).read_text().replace("epsilon = 0.12", "epsilon = -1.0")
    bad.write_text(text)
    with pytest.raises(ParameterError, match="epsilon"):
        ObserverParams.default(bad)
    bad.write_text(text.replace("epsilon = -1.0", "epsilon = 0.1\nunknown = 1"))
    with pytest.raises(ParameterError, match="unknown"):
        ObserverParams.default(bad)


def test_noise_lag_tradeoff_helper():
    from fishlab.identification.observer import noise_lag_tradeoff

    t = np.arange(0.0, 8.0, 1.0 / 30.0)
    pose, vel = _signal(t)
    out = noise_lag_tradeoff(
        t, np.column_stack([pose, vel]), CameraModel.default(), [0.05, 0.2], np.random.default_rng(1)
    )
    assert out["noise"].shape == (2, 3) and np.all(np.isfinite(out["lag"]))
    assert np.all(out["noise"][0] > out["noise"][1]) and np.all(out["lag"][0] < out["lag"][1])


def _frame_by_frame(obs, times, poses):
    rows = []
    for t, pose in zip(times, poses, strict=True):
        est = obs.update(t, pose)
        acc = est.acceleration_body if est.acceleration_body is not None else np.zeros(3)
        rows.append((est.t, est.valid, est.measured, np.concatenate([est.pose, est.velocity_body, acc])))
    return rows


def _batched(obs, times, poses, cuts):
    t_out, valid, measured, values = [], [], [], []
    for t, pose in zip(np.split(times, cuts), np.split(poses, cuts), strict=True):
        est = obs.update_many(t, pose)
        acc = est.acceleration_body if est.acceleration_body is not None else np.zeros((len(t), 3))
        t_out.append(est.t), valid.append(est.valid), measured.append(est.measured)
        values.append(np.column_stack([est.pose, est.velocity_body, acc]))
    return np.concatenate(t_out), np.concatenate(valid), np.concatenate(measured), np.vstack(values)


@pytest.mark.parametrize("extended", [False, True])
def test_update_many_matches_update_frame_by_frame(extended):
    """The compiled batch path (run_trial's) gives update()'s estimates to 1e-9 relative."""
    rng = np.random.default_rng(7)
    t = np.arange(0.0, 40.0, 1.0 / 30.0)
    pose, vel = _signal(t)
    cam = CameraModel.default().with_values(dropout_probability=0.3)  # many gaps, some long
    meas = cam.measure(t, np.column_stack([pose, vel]), rng)
    meas[:7] = np.nan  # no marker before the first pose
    meas[300:345] = np.nan  # a gap longer than max_gap
    one, many = PoseObserver(extended=extended), PoseObserver(extended=extended)
    ref = _frame_by_frame(one, t, meas)
    cuts = np.cumsum(rng.integers(1, 60, size=len(t)))  # chunks of 1..59 frames, a lone frame among them
    cuts = np.concatenate([[3, 4], cuts[cuts > 4]])
    cuts = cuts[cuts < len(t)]
    t_out, valid, measured, values = _batched(many, t, meas, cuts)
    assert np.array_equal(t_out, [r[0] for r in ref])
    assert np.array_equal(valid, [r[1] for r in ref]) and np.array_equal(measured, [r[2] for r in ref])
    expected = np.array([r[3] for r in ref])
    scale = np.abs(expected).max(axis=0)
    assert np.all(np.abs(values - expected) <= 1e-9 * scale)
    assert np.array_equal(values[:7], np.zeros((7, 9)))
    # afterwards the observer is where the frame-by-frame one is: both continue identically
    assert np.allclose(many.inertial_state(), one.inertial_state(), rtol=1e-9, atol=0)
    a, b = one.update(t[-1] + 0.04, pose[-1]), many.update(t[-1] + 0.04, pose[-1])
    assert np.allclose(a.state(), b.state(), rtol=1e-9, atol=1e-12) and a.valid == b.valid


def test_update_many_is_bitwise_update_where_matmul_sums_with_fma():
    """The closed loop amplifies 1e-15 differences (walls, saturated fins): where NumPy's matmul
    sums small products as the compiled kernel does (first product rounded, then FMAs: OpenBLAS
    on FMA hardware), the two paths give the same bits, so run_trial's results do not move."""
    from fishlab.identification.observer import _row_times

    rng = np.random.default_rng(3)
    probe_a, probe_b = rng.normal(size=(3, 3)) * 1e3, rng.normal(size=(3, 3))
    out = np.zeros((3, 3))
    _row_times(probe_a, probe_b, out)
    if not np.array_equal(out, probe_a @ probe_b.T):
        pytest.skip("this NumPy/BLAS sums small matrix products otherwise (the 1e-9 test still holds)")
    t = np.arange(0.0, 20.0, 1.0 / 30.0)
    pose, vel = _signal(t)
    meas = CameraModel.default().with_values(dropout_probability=0.2).measure(
        t, np.column_stack([pose, vel]), rng)  # fmt: skip
    for extended in (False, True):
        ref = _frame_by_frame(PoseObserver(extended=extended), t, meas)
        cuts = np.arange(30, len(t), 30)
        _, valid, _, values = _batched(PoseObserver(extended=extended), t, meas, cuts)
        assert np.array_equal(values, np.array([r[3] for r in ref]))
        assert np.array_equal(valid, [r[1] for r in ref])


def test_update_many_repeated_stamps_and_time_going_backwards():
    times = np.array([0.0, 0.1, 0.1, 0.2, 0.2])
    poses = np.array([[0, 0, 0], [0.01, 0, 0.1], [0.5, 0.5, 0.5], [0.02, 0, 0.2], [np.nan] * 3])
    ref = _frame_by_frame(PoseObserver(), times, poses)
    t_out, valid, measured, values = _batched(PoseObserver(), times, poses, [])
    assert np.array_equal(t_out, [r[0] for r in ref]) and np.array_equal(measured, [r[2] for r in ref])
    assert np.array_equal(valid, [r[1] for r in ref])
    assert np.allclose(values, [r[3] for r in ref], rtol=1e-12, atol=1e-15)
    obs = PoseObserver()
    obs.update_many(times[:2], poses[:2])
    with pytest.raises(ValueError, match="time went backwards"):
        obs.update_many(np.array([0.15, 0.05]), poses[:2])
    assert obs.state()[0] != 0.0 and obs._last.t == 0.15  # the frame before the bad one was processed
    with pytest.raises(ValueError, match=r"need times \(n,\) and poses \(n, 3\)"):
        obs.update_many(times, poses[:, :2])
    with pytest.raises(ValueError, match="finite or NaN"):
        obs.update_many([1.0], [[np.inf, 0.0, 0.0]])
