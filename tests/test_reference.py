"""Reference trajectories: exact closed form, the paper's reference, ready-made shapes in the tank."""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.integrate import solve_ivp

from fishlab.params import ParameterError, data_path
from fishlab.reference import (
    Reference,
    ReferenceSample,
    circle_reference,
    figure_eight_reference,
    lawnmower_reference,
    paper_reference,
    piecewise_reference,
)
from fishlab.settings import ExperimentConfig

READY_MADE = [paper_reference, circle_reference, figure_eight_reference, lawnmower_reference]


def _numerical(ref: Reference, times):
    """The reference kinematics integrated numerically (tight RK45), segment by segment."""
    out = []
    x = np.array([ref.X0[0], ref.Y0[0], ref.psi0[0]])
    t_prev = ref.t0
    bounds = [*ref.t_start[1:].tolist(), np.inf]
    for k, t_end in enumerate(bounds):
        u, v, w = ref.u_r[k], ref.v_r[k], ref.omega_r[k]

        def rhs(_t, y, u=u, v=v, w=w):
            c, s = math.cos(y[2]), math.sin(y[2])
            return [u * c - v * s, u * s + v * c, w]

        inside = times[(times >= t_prev) & (times < t_end)]
        stop = min(t_end, times.max())
        if stop > t_prev:
            sol = solve_ivp(rhs, (t_prev, stop), x, rtol=1e-11, atol=1e-13, dense_output=True)
            out.extend(sol.sol(tt) for tt in inside)
            x = sol.y[:, -1]
        else:
            out.extend(x.copy() for _ in inside)
        t_prev = t_end
        if t_end > times.max():
            break
    return np.array(out)


def test_paper_reference_is_section_IV_B():
    ref = paper_reference()
    assert ref.t_start.tolist() == [0.0, 30.0, 35.0, 150.0, 180.0]
    assert ref.u_r.tolist() == [-0.005, -0.005, -0.005, 0.007, 0.004]
    assert ref.omega_r.tolist() == [0.0, 0.01, 0.02, 0.0, -0.02]
    assert np.all(ref.v_r == 0.0)
    s0 = ref.sample(0.0)
    assert s0.psi_r == math.pi
    cfg = ExperimentConfig.default()
    assert (s0.X_r, s0.Y_r) == (cfg.paper_start_x, cfg.paper_start_y)
    assert ref.duration == cfg.duration == 240.0


def test_paper_reference_matches_numerical_integration():
    ref = paper_reference()
    times = np.linspace(0.0, 240.0, 97)
    exact = ref.pose(times)
    numeric = _numerical(ref, times)
    np.testing.assert_allclose(exact, numeric, atol=1e-9)
    # a hand check: 30 s straight backwards at heading pi moves +0.15 m along X
    np.testing.assert_allclose(ref.pose(30.0), [ref.X0[0] + 0.15, ref.Y0[0], math.pi], atol=1e-15)
    # the 115 s arc of radius u/omega = -0.25 m turns the heading by 2.3 rad
    assert ref.pose(150.0)[2] == pytest.approx(math.pi + 0.05 + 2.3, abs=1e-12)


def test_closed_form_is_continuous_at_switches():
    ref = paper_reference()
    for ts in ref.switch_times:
        before, after = ref.pose(ts - 1e-9), ref.pose(ts)
        np.testing.assert_allclose(before, after, atol=1e-10)


def test_V_r_and_four_quadrant_psibar_r():
    ref = paper_reference()
    for t in (0.0, 10.0, 32.0, 100.0, 149.9):
        s = ref.sample(t)
        assert s.V_r == pytest.approx(0.005)
        assert s.psibar_r == math.pi  # atan2(0, u_r < 0), not arctan(0 / u_r) = 0
    for t, V in ((150.0, 0.007), (170.0, 0.007), (180.0, 0.004), (239.0, 0.004)):
        s = ref.sample(t)
        assert s.V_r == pytest.approx(V)
        assert s.psibar_r == 0.0
    s = ref.sample(100.0)
    assert (s.dV_r, s.dpsibar_r, s.domega_r) == (0.0, 0.0, 0.0)
    assert s.omega_r == 0.02
    assert isinstance(s, ReferenceSample)
    assert s.controller_tuple() == (s.V_r, 0.0, s.psibar_r, 0.0, s.omega_r, 0.0)


def test_sway_velocity_and_negative_zero():
    ref = piecewise_reference([(0.0, 0.0, 0.0, 0.01), (5.0, -0.01, 0.0, -0.0)], psi0=0.0, duration=10.0)
    s = ref.sample(1.0)
    assert s.psibar_r == pytest.approx(math.pi / 2)
    assert s.V_r == pytest.approx(0.01)
    np.testing.assert_allclose(ref.pose(5.0), [0.0, 0.05, 0.0], atol=1e-15)  # sway moves along +Y
    assert ref.sample(6.0).psibar_r == math.pi  # -0.0 sway must not give -pi


@settings(max_examples=25, deadline=None)
@given(
    st.lists(
        st.tuples(
            st.floats(0.5, 20.0), st.floats(-0.02, 0.02), st.floats(-0.1, 0.1), st.floats(-0.01, 0.01)
        ),
        min_size=1,
        max_size=4,
    ),
    st.floats(-4.0, 4.0),
)
def test_closed_form_matches_integration_for_random_segments(steps, psi0):
    t, segments = 0.0, []
    for length, u, w, v in steps:
        segments.append((t, u, w, v))
        t += length
    ref = piecewise_reference(segments, psi0, start=(0.3, -0.2), duration=t)
    times = np.linspace(0.0, t, 23)
    np.testing.assert_allclose(ref.pose(times), _numerical(ref, times), atol=1e-9)


def test_pose_is_vectorised_sample():
    ref = paper_reference()
    times = np.array([0.0, 29.99, 30.0, 77.7, 150.0, 200.5])
    poses = ref.pose(times)
    assert poses.shape == (6, 3)
    for t, p in zip(times, poses, strict=True):
        s = ref.sample(t)
        np.testing.assert_array_equal(p, [s.X_r, s.Y_r, s.psi_r])
    assert ref.pose(np.zeros((2, 3))).shape == (2, 3, 3)
    np.testing.assert_array_equal(ref.velocity([10.0, 160.0]), [[-0.005, 0.0, 0.0], [0.007, 0.0, 0.0]])


@pytest.mark.parametrize("make", READY_MADE)
def test_ready_made_references_fit_the_tank_with_margin(make):
    ref = make()
    cfg = ExperimentConfig.default()
    assert ref.fits_tank(cfg)
    x0, x1, y0, y1 = ref.extent(step=0.01)
    m = cfg.tank_margin
    assert m <= x0 < x1 <= cfg.tank_length - m
    assert m <= y0 < y1 <= cfg.tank_width - m


def test_fits_tank_can_fail():
    cfg = ExperimentConfig.default()
    big = circle_reference(radius=0.6, speed=0.01)
    assert not big.fits_tank(cfg)


def test_circle_closes_and_has_its_radius():
    ref = circle_reference()
    cfg = ExperimentConfig.default()
    cx, cy = cfg.tank_centre
    times = np.linspace(0.0, ref.duration, 200)
    p = ref.pose(times)
    np.testing.assert_allclose(np.hypot(p[:, 0] - cx, p[:, 1] - cy), cfg.circle_radius, atol=1e-12)
    np.testing.assert_allclose(p[-1, :2], p[0, :2], atol=1e-12)
    assert p[-1, 2] - p[0, 2] == pytest.approx(2 * math.pi)


def test_figure_eight_crosses_the_centre():
    ref = figure_eight_reference()
    centre = ExperimentConfig.default().tank_centre
    lap = ref.duration / 2
    for t in (0.0, lap, ref.duration):
        np.testing.assert_allclose(ref.pose(t)[:2], centre, atol=1e-12)
    assert ref.pose(lap)[2] == pytest.approx(ref.pose(0.0)[2] - 2 * math.pi)
    assert ref.pose(ref.duration)[2] == pytest.approx(ref.pose(0.0)[2])
    x = ref.pose(np.linspace(0, ref.duration, 400))[:, 0]
    assert x.min() < centre[0] - 0.3 and x.max() > centre[0] + 0.3  # one lobe on each side


def test_lawnmower_lanes():
    cfg = ExperimentConfig.default()
    ref = lawnmower_reference()
    n = int(cfg.mower_lanes)
    assert len(ref.t_start) == 2 * n - 1
    lane_y = ref.Y0[::2]
    np.testing.assert_allclose(np.diff(lane_y), cfg.mower_lane_spacing, atol=1e-12)
    np.testing.assert_allclose(np.cos(ref.psi0[::2]), [(-1.0) ** k for k in range(n)], atol=1e-12)
    assert ref.pose(ref.t_end)[1] == pytest.approx(lane_y[-1])


@pytest.mark.parametrize(
    ("segments", "match"),
    [
        ([], "empty"),
        ([(0.0, 0.01, 0.0), (0.0, 0.01, 0.1)], "strictly increasing"),
        ([(0.0, 0.01, 0.0), (5.0, 0.01, 0.1), (3.0, 0.0, 0.0)], "strictly increasing"),
        ([(0.0, float("nan"), 0.0), (1.0, 0.0, 0.0)], "finite"),
        ([(0.0, 0.01), (1.0, 0.0)], "expected"),
        ([(0.0, "a", 0.0), (1.0, 0.0, 0.0)], "numbers"),
    ],
)
def test_bad_segments_raise(segments, match):
    with pytest.raises(ValueError, match=match):
        piecewise_reference(segments, psi0=0.0)


def test_bad_queries_raise():
    ref = paper_reference()
    with pytest.raises(ValueError, match="starts at"):
        ref.sample(-1.0)
    with pytest.raises(ValueError, match="finite"):
        ref.pose([0.0, float("nan")])
    with pytest.raises(ValueError, match="duration"):
        piecewise_reference([(0.0, 0.01, 0.0)], psi0=0.0)
    with pytest.raises(ValueError, match="duration"):
        piecewise_reference([(0.0, 0.01, 0.0)], psi0=0.0, duration=-1.0)
    with pytest.raises(ValueError, match="start"):
        piecewise_reference([(0.0, 0.01, 0.0)], psi0=0.0, start=(0.0,), duration=1.0)
    with pytest.raises(ValueError, match="radius"):
        circle_reference(radius=-1.0)
    with pytest.raises(ValueError, match="lanes"):
        lawnmower_reference(lanes=0)


def test_experiment_file_is_strict(tmp_path):
    text = data_path("experiment.toml").read_text()
    assert ExperimentConfig.from_toml(data_path("experiment.toml")) == ExperimentConfig.default()
    assert ExperimentConfig.default() is ExperimentConfig.default()  # cached
    bad = tmp_path / "bad.toml"
    bad.write_text(text.replace("t_start = 30.0", "t_start = -30.0"))
    with pytest.raises(ParameterError, match=r"\[paper_segment_2\] t_start"):
        ExperimentConfig.from_toml(bad)
    bad.write_text(text.replace("margin = 0.1 ", "margin = -0.1 "))
    with pytest.raises(ParameterError, match=r"\[tank\] margin"):
        ExperimentConfig.from_toml(bad)
    bad.write_text(text + "\n[extra]\nx = 1\n")
    with pytest.raises(ParameterError, match="unknown section"):
        ExperimentConfig.from_toml(bad)
    bad.write_text(text.replace("lanes = 3.0", "lanes = 2.5"))
    with pytest.raises(ParameterError, match="whole number"):
        ExperimentConfig.from_toml(bad)


def test_every_experiment_entry_has_a_comment():
    for line in data_path("experiment.toml").read_text().splitlines():
        if "=" in line and not line.lstrip().startswith("#"):
            assert "#" in line, f"no unit comment on: {line}"
