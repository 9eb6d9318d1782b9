"""Smoke tests of the notebook figures moved into fishlab.viz (pid, yaw, scaling): they draw what
they are given and reject what they cannot draw."""

import math

import matplotlib.pyplot as plt
import numpy as np
import pytest

from fishlab.control import PID, PIDGains
from fishlab.control.pid_analysis import (
    describing_function_damping,
    heading_loop,
    limit_cycle,
    linearize,
    straight_line_run,
    swimming_point,
)
from fishlab.experiment import yaw
from fishlab.model import BeatPair
from fishlab.scaling import COMPONENTS, TrajectoryComparison, default_scaling
from fishlab.viz import pid as vpid
from fishlab.viz import scaling as vscaling
from fishlab.viz import yaw as vyaw


@pytest.fixture(autouse=True)
def _close():
    yield
    plt.close("all")


def test_pid_figures(robot):
    pt = swimming_point(robot, math.radians(20))
    A, B = linearize(robot, pt)
    g = PIDGains.paper()
    L2 = heading_loop(A, B, g)
    fig = vpid.plot_loop_responses({"heading": (L2, "pid")}, 1.0, n=20)
    assert len(fig.axes[0].lines) == 2  # the response and the unit line
    damped = heading_loop(A, B, g, 1.0, describing_function_damping(robot, 0.2))
    loops = [(L2, "d = 0", "pid"), (damped, "d", "averaged")]
    fig, radii = vpid.plot_step_responses({"h": ("psi", loops)}, 10.0)
    assert radii[0][0] > 1.0 > radii[0][1]  # unstable without yaw damping, stable with it
    cycle = limit_cycle(robot, PID(robot), pt, A, B, g, steps=25, settle=5.0)
    assert len(vpid.plot_limit_cycle(cycle).axes[0].lines) == 3
    run = straight_line_run(PID(robot), robot, -0.005, math.pi, [1.05, 0.62, math.pi + 0.1, 0, 0, 0], 5)
    fig = vpid.plot_straight_runs({"a": run, "b": run})
    assert len(fig.axes[3].lines) == 2
    with pytest.raises(ValueError, match="one to three"):
        vpid.plot_straight_runs({})


def test_yaw_figures(robot):
    pair = BeatPair.single(robot, math.radians(30), 3.0)
    beat = yaw.within_beat_yaw(robot, pair)
    fig = vyaw.plot_within_beat_yaw({"Table I": beat}, 0.1)
    assert len(fig.axes[0].lines) == 3
    with pytest.raises(ValueError, match="no beat"):
        vyaw.plot_within_beat_yaw({}, 0.1)
    sweep = yaw.YawSweep(np.array([1.0, 2.0]), np.array([1e-3, 2e-3]), np.array([0.01, 0.02]),
                         np.array([0.1, 0.1]))  # fmt: skip
    assert len(vyaw.plot_yaw_ratio_sweep(sweep, 1.5, "x").axes[0].lines) == 3


def test_scaling_figures(robot):
    scaling = default_scaling()
    gA = robot.amplitude_max
    points = {"gammaA": np.array([gA, gA]), "zeta": np.array([0.5, 2.0]),
              "symmetric": np.array([False, True]), "K": np.ones((2, 3)),
              "weak": np.zeros((2, 3), dtype=bool)}  # fmt: skip
    fig = vscaling.plot_point_values(scaling, points, [gA], robot.zeta_min, robot.zeta_max)
    assert [ax.get_title() for ax in fig.axes] == list(COMPONENTS)
    t = np.arange(3.0)
    states = np.zeros((3, 6))
    cmp = TrajectoryComparison(t, states, states + 0.01, states, np.full(3, 0.01), np.zeros(3))
    pair = BeatPair.single(robot, 0.3, 2.0)
    assert len(vscaling.plot_validation_paths([cmp] * 4, [pair] * 4, (0, 1, 2, 3)).axes) == 4
    assert len(vscaling.plot_validation_errors([cmp, cmp], 60.0).axes[0].patches) == 4
    fig = vscaling.plot_bias_sensitivity({45.0: scaling}, math.radians(20), robot.zeta_min, robot.zeta_max)
    assert all(len(ax.lines) == 1 for ax in fig.axes)
