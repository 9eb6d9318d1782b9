"""The plant's blade element with and without the body's motion (fishlab.model.BLADE_MODELS)."""

import math

import numpy as np
import pytest

from fishlab.experiment.simulation import run_trial
from fishlab.fins import averaged_fin_forces
from fishlab.model import BLADE_MODELS, BeatPair, fin_load, plant_cycle_average, plant_rhs, simulate_plant
from fishlab.reference import paper_reference

KINEMATICS = [(0.3, 2.0, -5.0), (0.9, -3.1, 12.0), (1.4, 0.0, 40.0), (0.785, 7.0, 0.0)]


def test_blade_models_listed():
    assert BLADE_MODELS == ("full", "reduced")


@pytest.mark.parametrize("side", ["right", "left"])
def test_both_forms_agree_with_the_body_at_rest(robot, side):
    for g, gd, gdd in KINEMATICS:
        full = fin_load((0.0, 0.0, 0.0), g, gd, gdd, robot, side)
        reduced = fin_load((0.0, 0.0, 0.0), g, gd, gdd, robot, side, blade="reduced")
        assert full == reduced


@pytest.mark.parametrize("side", ["right", "left"])
def test_the_forms_differ_with_body_motion(robot, side):
    g, gd, gdd = 0.9, 2.5, -4.0
    at_rest = fin_load((0.0, 0.0, 0.0), g, gd, gdd, robot, side, blade="reduced")
    for velocity in ((0.02, 0.0, 0.0), (0.0, -0.01, 0.0), (0.0, 0.0, 0.3), (0.01, 0.004, -0.2)):
        full = np.array(fin_load(velocity, g, gd, gdd, robot, side))
        reduced = np.array(fin_load(velocity, g, gd, gdd, robot, side, blade="reduced"))
        assert np.max(np.abs(full - reduced)) > 1e-3 * np.max(np.abs(reduced))
        # the reduced element does not see the body's motion at all
        assert tuple(reduced) == at_rest


def test_reduced_cycle_average_is_the_exact_bessel_form(robot):
    """Forces: (11), (12) untruncated (decision 3), at rest and, since the reduced load ignores
    the body's motion, at any velocity. Moment: (13)'s C_p f_x plus the moment of the load's
    distribution along the span, (rho lambda D_p S_p^4 / 8) <gdot|gdot|>, which (13) leaves out by
    taking the force at the pivot."""
    pair = BeatPair(robot.beat(math.radians(35), 3.0), robot.beat(math.radians(15), 0.5))
    span_coef = robot.water_density * robot.normal_force_coef * robot.fin_chord * robot.fin_span**4 / 8
    for velocity in ((0.0, 0.0, 0.0), (0.015, -0.003, 0.2)):
        avg = plant_cycle_average(robot, pair, velocity, blade="reduced")
        for row, (beat, side, sigma) in enumerate(((pair.right, "right", -1.0), (pair.left, "left", 1.0))):
            exact = averaged_fin_forces(beat, robot, side, exact=True)
            assert avg[row, :2] == pytest.approx(exact[:2], rel=1e-9)
            zeta, period = beat.zeta, beat.period
            mean_gd_abs_gd = beat.gammaA**2 * math.pi**2 * (zeta**2 - 1) / (2 * zeta * period**2)
            span_moment = -sigma * span_coef * mean_gd_abs_gd / robot.J3
            assert avg[row, 2] == pytest.approx(exact[2] + span_moment, rel=1e-9)
    # with the body moving the full form's average is another one
    full = plant_cycle_average(robot, pair, (0.015, -0.003, 0.2))
    reduced = plant_cycle_average(robot, pair, (0.015, -0.003, 0.2), blade="reduced")
    assert np.max(np.abs(full - reduced)) > 0.01 * np.max(np.abs(reduced))


def test_plant_with_either_blade_model(robot):
    pair = BeatPair(robot.beat(math.radians(35), 3.0), robot.beat(math.radians(20), 3.0))
    x0 = np.array([0.0, 0.0, 0.3, 0.01, 0.0, 0.05])
    rest = np.array([0.0, 0.0, 0.3, 0.0, 0.0, 0.0])
    for t in (0.05, 0.4, 0.8):
        for state, same in ((rest, True), (x0, False)):
            full = plant_rhs(t, state, pair, robot)
            assert np.array_equal(full, plant_rhs(t, state, pair, robot, blade="reduced")) == same
    full = simulate_plant(robot, [pair] * 10, x0)
    reduced = simulate_plant(robot, [pair] * 10, x0, blade="reduced")
    assert np.array_equal(full.t, reduced.t)
    assert np.max(np.abs(full.final - reduced.final)) > 1e-3
    assert np.array_equal(simulate_plant(robot, [pair] * 10, x0, blade="full").x, full.x)  # the default


def test_trial_records_and_uses_the_blade_model():
    ref = paper_reference()
    full = run_trial("pid", ref, seed=1, duration=8.0)
    reduced = run_trial("pid", ref, seed=1, duration=8.0, blade="reduced")
    assert full.info["blade"] == "full" and reduced.info["blade"] == "reduced"
    assert np.array_equal(full.initial_state, reduced.initial_state)
    assert not np.array_equal(full.state, reduced.state)


def test_unknown_blade_model_is_rejected(robot):
    pair = BeatPair.still(robot)
    with pytest.raises(ValueError, match="blade must be one of"):
        simulate_plant(robot, [pair], np.zeros(6), blade="none")
    with pytest.raises(ValueError, match="blade must be one of"):
        fin_load((0.0, 0.0, 0.0), 0.3, 1.0, 0.0, robot, blade=True)
    with pytest.raises(ValueError, match="blade must be one of"):
        run_trial("pid", paper_reference(), duration=2.0, blade="partial")


def test_a_trial_spec_carries_the_blade_model():
    from fishlab.experiment.sweep import TrialSpec

    spec = TrialSpec("pid", 1, duration=8.0, loop={"blade": "reduced"})
    assert spec.trial_kwargs()["blade"] == "reduced"
    assert TrialSpec.from_json(spec.to_json()) == spec
    trial = spec.run()
    assert trial.info["blade"] == "reduced"
    assert np.array_equal(trial.state, run_trial("pid", paper_reference(), seed=1, duration=8.0,
                                                 blade="reduced").state)  # fmt: skip
