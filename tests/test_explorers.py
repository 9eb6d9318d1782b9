"""The notebooks' interactive explorers (fishlab.viz.explorers): controls, static figures, widgets."""

import math
import re

import matplotlib
import numpy as np
import pytest

from fishlab.config import ParameterError
from fishlab.fins import averaged_fin_forces
from fishlab.viz import explorers as ex

matplotlib.use("Agg", force=True)


@pytest.fixture(scope="module")
def all_explorers(robot):
    return {
        "fin_beat": ex.fin_beat_explorer(robot),
        "backstepping": ex.backstepping_explorer(robot),
        "pid": ex.pid_explorer(robot, beats=10),
        "trial": ex.trial_explorer(robot),
        "yaw": ex.yaw_inertia_explorer(robot),
    }


def test_every_slider_label_names_a_unit(all_explorers):
    for name, explorer in all_explorers.items():
        for arg, control in explorer.controls.items():
            if isinstance(control, ex.Slider):
                assert re.search(r"\([^)]+\)", control.label), (name, arg, control.label)
                assert control.min <= control.value <= control.max


def test_zeta_sliders_are_logarithmic_over_the_paper_range(all_explorers, robot):
    for name in ("fin_beat", "yaw"):
        zeta = all_explorers[name].controls["zeta"]
        assert zeta.log and math.isclose(zeta.min, 1 / 3.5) and math.isclose(zeta.max, 3.5)
        assert math.isclose(zeta.min, robot.zeta_min) and math.isclose(zeta.max, robot.zeta_max)
        w = zeta.widget()
        assert type(w).__name__ == "FloatLogSlider" and w.base == 10
        assert math.isclose(10**w.min, zeta.min) and math.isclose(10**w.max, zeta.max)


def test_widgets_build_with_untruncated_labels(all_explorers):
    for explorer in all_explorers.values():
        box = explorer.widget()
        controls = [c for c in box.children if hasattr(c, "description") and c.description]
        assert len(controls) == len(explorer.controls)
        for c in controls:
            assert c.style.description_width == "initial"
            assert not getattr(c, "continuous_update", False)  # one simulation per release, not per pixel


def test_fin_beat_static_matches_the_package(all_explorers, robot):
    import matplotlib.pyplot as plt

    fig, data = all_explorers["fin_beat"].static()
    beat = robot.beat(math.radians(30.0), 2.0)
    assert np.allclose(data["truncated"], averaged_fin_forces(beat, robot, "right"), rtol=1e-12)
    assert np.allclose(data["exact"], averaged_fin_forces(beat, robot, "right", exact=True), rtol=1e-12)
    assert len(fig.axes) >= 3  # angle, reaction, averages side by side
    plt.close(fig)
    # a fin that would leave the servo range is refused, naming the bound
    with pytest.raises(ParameterError, match=r"gamma_A = 30 deg at gamma_0 = 10 deg sweeps the fin over "
                       r"\[-20, 40\] deg, outside the servo range .*\[0, 180\] deg.*gamma_A <= 10 deg"):
        all_explorers["fin_beat"].static(gamma0_deg=10.0, gammaA_deg=30.0)
    with pytest.raises(ParameterError, match="exceeds amplitude_max_deg = 40 deg"):
        all_explorers["fin_beat"].static(gammaA_deg=41.0)


def test_the_amplitude_slider_follows_the_bias(all_explorers):
    """The widget never offers a fin outside the servo range: gamma_A's maximum is
    min(gamma_A,max, gamma_0 - angle_min, angle_max - gamma_0)."""
    box = all_explorers["fin_beat"].widget()
    bias, amplitude = (next(c for c in box.children if getattr(c, "description", "").startswith(p))
                       for p in ("\u03b3\u2080", "\u03b3_A"))  # gamma_0, gamma_A  # fmt: skip
    assert amplitude.max == 40.0 and amplitude.value == 30.0
    bias.value = 10.0
    assert amplitude.max == 10.0 and amplitude.value == 10.0  # clamped with it
    bias.value = 60.0
    assert amplitude.max == 40.0


def test_backstepping_explorer_segments_and_gains(all_explorers):
    import matplotlib.pyplot as plt

    explorer = all_explorers["backstepping"]
    segments = explorer.controls["segment"].options
    assert len(segments) == 5 and segments[3].startswith("150-180 s")
    fig, data = explorer.static(segment=segments[3])
    assert data["t0"] == 150.0 and data["duration"] == 30.0 and data["V2_increase"] <= 1e-12
    plt.close(fig)
    fig, data = explorer.static(K1=0.01)  # violates K1 > 1/(4 K_Xe)
    assert not data["conditions_hold"] and "VIOLATED" in fig.axes[0].get_title()
    plt.close(fig)


def test_pid_and_trial_and_yaw_explorers_run(all_explorers):
    import matplotlib.pyplot as plt

    fig, data = all_explorers["pid"].static()
    assert data["radius_heading"] > 1.0 > data["radius_distance"]  # notebook 05's finding
    plt.close(fig)
    trial = all_explorers["trial"]
    fig, data = trial.static(reference="circle", scaling="unit", gamma0_deg=60.0, duration=20.0)
    assert set(data) == {"backstepping", "pid"}
    # finite, but for the steady state: 20 s is shorter than its 40 s window
    steady = "steady_state_orientation_error_deg"
    assert all(math.isfinite(v) == (k != steady) for k, v in data["pid"].items())
    plt.close(fig)
    fig, data = all_explorers["yaw"].static(J3_factor=10.0)
    assert abs(data["mean_scaled"]) > 5 * abs(data["mean_table_i"])  # inertia filters the wag
    plt.close(fig)
    with pytest.raises(ValueError, match="reference"):
        ex.make_reference("spiral")
