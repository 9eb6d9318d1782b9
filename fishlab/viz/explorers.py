# ruff: noqa: RUF001  (slider labels and titles use Greek letters: they are the paper's symbols)
"""Interactive explorers for the notebooks: sliders that re-run a short computation and redraw.

Each explorer is an :class:`Explorer`: a figure function (keyword arguments with defaults, returns
``(fig, data)``: a matplotlib figure and a dict of the numbers it shows) and the controls that
vary its arguments. A notebook calls :meth:`Explorer.static` once (the default setting, a figure
it saves and asserts on, so headless runs need no widget), then shows :meth:`Explorer.widget`,
which redraws the figure when a slider is released.

Controls are plain data (:class:`Slider`, :class:`Choice`); the ipywidgets are built only by
:meth:`Explorer.widget`. Slider labels carry their units; power-to-recovery ratios use a
logarithmic slider (``zeta`` and ``1/zeta`` sit symmetrically about 1).

The computations are short (well under a few seconds per update on the project's machine) and
all live in the package: the averaged-model closed loops of :mod:`fishlab.control`, the
trials of :mod:`fishlab.experiment.simulation`, the within-beat yaw of :mod:`fishlab.experiment.yaw`.

* :func:`fin_beat_explorer` (notebook 01): eq. (9) and the reduced reaction with (11)-(12) and
  the exact averages, over ``gamma_0``, ``gamma_A``, ``zeta``; the amplitude slider's maximum
  follows the bias, so that the fin stays in the servo range (:attr:`Explorer.limits`), and a
  setting outside it is refused;
* :func:`backstepping_explorer` (notebook 04): the outer loop's gains and the reference segment,
  closed loop on the averaged model (10) with ``u = v``;
* :func:`pid_explorer` (notebook 05): the six PID gains, closed loop on the averaged model along a
  straight reference, with the linear sampled loops' spectral radii;
* :func:`trial_explorer` (notebook 06): reference, scaling and fin bias ``gamma_0``, one short
  trial per controller on the fin-resolved plant;
* :func:`yaw_inertia_explorer` (notebook 08): ``J3`` (as a multiple of Table I's), amplitude and
  ``zeta``, the within-beat yaw of the plant against the averaged model.

May import: everything below :mod:`fishlab.viz`.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from fishlab.params import FinBeat, ParameterError, RobotParams
from fishlab.viz.style import COLORS, new_figure

__all__ = [
    "Slider",
    "Choice",
    "Explorer",
    "fin_beat_explorer",
    "backstepping_explorer",
    "pid_explorer",
    "trial_explorer",
    "yaw_inertia_explorer",
    "segment_labels",
]

#: Width of a control (labels are never truncated: ``description_width`` is "initial").
CONTROL_WIDTH = "560px"


@dataclass(frozen=True)
class Slider:
    """A float slider. ``label`` names the quantity and its unit, e.g. ``"γ₀ fin bias (deg)"``.

    ``log=True``: a :class:`ipywidgets.FloatLogSlider` (base 10) over ``[min, max]`` (both > 0).
    """

    label: str
    value: float
    min: float
    max: float
    step: float | None = None
    log: bool = False
    fmt: str = ".3g"

    def __post_init__(self):
        if not (self.min <= self.value <= self.max):
            raise ValueError(f"Slider {self.label!r}: value {self.value} outside [{self.min}, {self.max}]")
        if self.log and self.min <= 0:
            raise ValueError(f"Slider {self.label!r}: a log slider needs min > 0")

    def widget(self):
        """The ipywidgets slider (released-only updates: each update re-runs a simulation)."""
        import ipywidgets as w

        common = dict(description=self.label, value=self.value, continuous_update=False,
                      style={"description_width": "initial"}, layout=w.Layout(width=CONTROL_WIDTH),
                      readout_format=self.fmt)  # fmt: skip
        if self.log:
            lo, hi = math.log10(self.min), math.log10(self.max)
            return w.FloatLogSlider(base=10, min=lo, max=hi, step=(hi - lo) / 200, **common)
        step = self.step if self.step is not None else (self.max - self.min) / 100
        return w.FloatSlider(min=self.min, max=self.max, step=step, **common)


@dataclass(frozen=True)
class Choice:
    """A drop-down of ``options`` (strings); ``label`` says what is chosen."""

    label: str
    value: str
    options: tuple[str, ...]

    def __post_init__(self):
        if self.value not in self.options:
            raise ValueError(f"Choice {self.label!r}: {self.value!r} is not one of {self.options}")

    def widget(self):
        import ipywidgets as w

        return w.Dropdown(description=self.label, value=self.value, options=list(self.options),
                          style={"description_width": "initial"},
                          layout=w.Layout(width=CONTROL_WIDTH))  # fmt: skip


@dataclass
class Explorer:
    """A figure function and the controls of its keyword arguments (see the module docstring)."""

    figure: Callable[..., tuple]
    controls: dict[str, Slider | Choice]
    title: str = ""
    last: dict = field(default_factory=dict)  # the data of the latest drawing
    #: ``{control: bound(values) -> max}``: a slider whose upper bound follows the other controls
    #: (e.g. the amplitude's, which keeps the fin in the servo range at the chosen bias)
    limits: dict = field(default_factory=dict)

    def defaults(self) -> dict:
        """The controls' initial values, by argument name."""
        return {name: c.value for name, c in self.controls.items()}

    def static(self, **overrides):
        """``figure(**defaults)``: the figure a headless run saves, and its data."""
        fig, data = self.figure(**{**self.defaults(), **overrides})
        self.last = data
        return fig, data

    def widget(self):
        """An ipywidgets box: the controls above the figure, redrawn when a control changes."""
        import ipywidgets as w
        import matplotlib.pyplot as plt
        from IPython.display import display

        controls = {name: c.widget() for name, c in self.controls.items()}

        def follow(_change=None):
            values = {name: c.value for name, c in controls.items()}
            for name, bound in self.limits.items():
                controls[name].max = float(bound(values))  # ipywidgets clamps the value to it

        for name, c in controls.items():
            if name not in self.limits:
                c.observe(follow, names="value")
        follow()

        def draw(**values):
            fig, data = self.figure(**values)
            self.last = data
            display(fig)
            plt.close(fig)

        out = w.interactive_output(draw, controls)
        header = [w.HTML(f"<b>{self.title}</b>")] if self.title else []
        note = w.HTML("<i>Live copy of the figure above (which is the default setting, drawn and checked "
                      "without widgets): move a control and this one redraws.</i>")  # fmt: skip
        return w.VBox([*header, note, *controls.values(), out])


# --- notebook 01: the fin beat and its averages ----------------------------------------------------
def fin_beat_explorer(robot: RobotParams) -> Explorer:
    """Notebook 01: eq. (9) over one beat and the reduced reaction with (11)-(12) and the exact
    averages, for ``gamma_0`` (deg), ``gamma_A`` (deg) and ``zeta`` (log slider over the paper's
    range ``[1/3.5, 3.5]``)."""
    from fishlab.viz.drawings import plot_beat_and_forces

    def amplitude_bound(gamma0_deg: float) -> float:
        """deg: the largest amplitude at this bias that keeps the fin in the servo range."""
        return min(math.degrees(robot.amplitude_max), gamma0_deg - math.degrees(robot.servo_min),
                   math.degrees(robot.servo_max) - gamma0_deg)  # fmt: skip

    def figure(gamma0_deg=45.0, gammaA_deg=30.0, zeta=2.0):
        bound = amplitude_bound(gamma0_deg)
        if gammaA_deg > bound + 1e-9:
            lo_deg, hi_deg = math.degrees(robot.servo_min), math.degrees(robot.servo_max)
            if gammaA_deg > math.degrees(robot.amplitude_max) + 1e-9:
                why = f"exceeds amplitude_max_deg = {math.degrees(robot.amplitude_max):g} deg"
            else:
                why = (f"sweeps the fin over [{gamma0_deg - gammaA_deg:g}, {gamma0_deg + gammaA_deg:g}] "
                       f"deg, outside the servo range [angle_min_deg, angle_max_deg] = [{lo_deg:g}, "
                       f"{hi_deg:g}] deg")
            raise ParameterError(f"fin beat explorer: gamma_A = {gammaA_deg:g} deg at gamma_0 = "
                                 f"{gamma0_deg:g} deg {why} ({robot.source}); at this bias gamma_A <= "
                                 f"{bound:g} deg")
        beat = FinBeat(math.radians(gamma0_deg), math.radians(gammaA_deg), robot.period, zeta)
        fig, axes = new_figure("double", 1, 3)
        data = plot_beat_and_forces(beat, robot, axes, return_averages=True)
        return fig, data

    lo = max(1.0, math.degrees(robot.servo_min) + 1.0)
    return Explorer(figure, {
        "gamma0_deg": Slider("γ₀ fin bias (deg)", 45.0, lo, 90.0, 1.0),
        "gammaA_deg": Slider("γ_A amplitude (deg; at most what keeps the fin in the servo range)", 30.0, 0.0,
                             math.degrees(robot.amplitude_max), 1.0),
        "zeta": Slider("ζ power/recovery ratio (-), log scale", 2.0, robot.zeta_min, robot.zeta_max,
                       log=True),
    }, "Fin beat (9) and averaged reaction (11)-(12)",
        limits={"gammaA_deg": lambda v: amplitude_bound(v["gamma0_deg"])})  # fmt: skip


# --- notebook 04: backstepping gains on the averaged model ------------------------------------------
def segment_labels(reference) -> list[str]:
    """One label per segment of a piecewise reference: ``"0-30 s: u_r = -0.005 m/s, ω_r = 0 rad/s"``."""
    starts = [*list(reference.t_start), reference.duration]
    labels = []
    for k in range(len(reference.t_start)):
        s = reference.sample(float(starts[k]))
        labels.append(f"{starts[k]:g}-{starts[k + 1]:g} s: u_r = {s.u_r:+.3g} m/s, "
                      f"ω_r = {s.omega_r:+.3g} rad/s")
    return labels


def backstepping_explorer(robot: RobotParams, gains=None, reference=None, horizon: float = 40.0,
                          offset=(0.3, -0.2, 1.0)) -> Explorer:  # fmt: skip
    """Notebook 04: the outer-loop gains ``K_Xe, K_Ye, K_psie, K1, K2, K3`` (1/s) and a segment
    of the paper's reference; the averaged model (10) in closed loop with ``u = v``
    (:func:`fishlab.control.backstepping.simulate_closed_loop`, continuous time) from ``offset``
    (m, m, rad) off the segment's start, for ``horizon`` s or the segment's length.

    The figure shows ``X_e, Y_e, psi_e`` (m, m, deg) and ``Vbar_2`` (33), and says whether the
    gain conditions below (38) hold. The auxiliary gains ``zeta_1..zeta_6`` stay the paper's.
    """
    from dataclasses import replace

    from fishlab.control import Backstepping, BacksteppingGains
    from fishlab.control.backstepping import simulate_closed_loop, v2_increase
    from fishlab.reference import paper_reference
    from fishlab.viz.diagram import plot_errors

    base = BacksteppingGains.paper() if gains is None else gains
    ref = paper_reference() if reference is None else reference
    labels = segment_labels(ref)
    ends = [*list(ref.t_start[1:]), ref.duration]

    def figure(K_Xe=base.K_Xe, K_Ye=base.K_Ye, K_psie=base.K_psie, K1=base.K1, K2=base.K2, K3=base.K3,
               segment=labels[0]):  # fmt: skip
        k = labels.index(segment)
        t0 = float(ref.t_start[k])
        T = min(horizon, float(ends[k]) - t0)
        g = replace(base, K_Xe=K_Xe, K_Ye=K_Ye, K_psie=K_psie, K1=K1, K2=K2, K3=K3)
        r0 = ref.sample(t0)
        x0 = [r0.X_r + offset[0], r0.Y_r + offset[1], r0.psi_r + offset[2], 0.0, 0.0, 0.0]
        res = simulate_closed_loop(Backstepping(robot, g), lambda t: ref.sample(t0 + t), x0, T,
                                   record_dt=0.2)  # fmt: skip
        fig, axes = new_figure("tall", 4, 1, sharex=True)
        t = t0 + res.t
        plot_errors(axes[:3], t, res.error, color=COLORS["backstepping"], label="actual error (14)")
        axes[3].semilogy(t, np.maximum(res.V2, 1e-16), color=COLORS["backstepping"])
        axes[3].set_ylabel(r"$\bar V_2$ (33)")
        axes[3].set_xlabel("t on the reference (s)")
        axes[2].set_xlabel("")
        ok = g.satisfies_conditions()
        axes[0].set_title(f"segment {segment}; gain conditions below (38) "
                          f"{'hold' if ok else 'VIOLATED'}", fontsize=8)  # fmt: skip
        switches = [s - t0 for s in ref.switch_times if t0 < s <= t0 + T + 1e-9]
        data = {"final_error": res.error[-1].copy(), "V2_0": float(res.V2[0]), "V2_T": float(res.V2[-1]),
                "V2_increase": float(v2_increase(res, switches)), "conditions_hold": ok, "t0": t0,
                "duration": T}  # fmt: skip
        return fig, data

    slider = functools.partial(_gain_slider, unit="1/s")
    return Explorer(figure, {
        "K_Xe": slider("K_Xe (29)", base.K_Xe), "K_Ye": slider("K_Ye (30)", base.K_Ye),
        "K_psie": slider("K_ψe (31)", base.K_psie), "K1": slider("K1 (35)", base.K1),
        "K2": slider("K2 (35)", base.K2), "K3": slider("K3 (35)", base.K3),
        "segment": Choice("reference segment (section IV-B)", labels[0], tuple(labels)),
    }, "Backstepping gains on the averaged model (u = v)")  # fmt: skip


def _gain_slider(name: str, value: float, unit: str, lo: float | None = None,
                 hi: float | None = None) -> Slider:  # fmt: skip
    """A log slider over ``[value/20, value*20]`` (gains span decades), labelled with its unit."""
    lo = value / 20.0 if lo is None else lo
    hi = value * 20.0 if hi is None else hi
    return Slider(f"{name} ({unit})", float(value), lo, hi, log=True, fmt=".3g")


# --- notebook 05: PID gains on the averaged model ---------------------------------------------------
def pid_explorer(robot: RobotParams, gains=None, beats: int = 60) -> Explorer:
    """Notebook 05: the six PID gains (SI units as read in notebook 05) and the swimming direction;
    the PID on the averaged model (:func:`fishlab.control.pid_analysis.straight_line_run`, one
    command per beat) along a straight reference for ``beats`` beats, and the spectral radii of
    the linear sampled loops (distance, heading) at those gains."""
    from dataclasses import replace

    import control as ct

    from fishlab.control import PID, PIDGains
    from fishlab.control.pid_analysis import (
        closed_loop_poles,
        linearize,
        pid_plants,
        pid_transfer_function,
        straight_line_run,
        swimming_point,
    )

    base = PIDGains.paper() if gains is None else gains
    point = swimming_point(robot, math.radians(20.0))
    P1, P2 = pid_plants(*linearize(robot, point))
    ts = robot.period
    P1d, P2d = ct.c2d(P1, ts, "zoh"), ct.c2d(P2, ts, "zoh")
    cases = {
        "backward (paper's first segment)": (-0.005, math.pi, [1.05, 0.62, math.pi + 0.1, 0, 0, 0]),
        "forward": (0.005, 0.0, [0.9, 0.65, 0.2, 0, 0, 0]),
    }

    def figure(KP1=base.KP1, KI1=base.KI1, KD1=base.KD1, KP2=base.KP2, KI2=base.KI2, KD2=base.KD2,
               direction="backward (paper's first segment)"):  # fmt: skip
        g = replace(base, KP1=KP1, KI1=KI1, KD1=KD1, KP2=KP2, KI2=KI2, KD2=KD2)
        radius = []
        for P, ch in ((P1d, 1), (P2d, 2)):
            loop = pid_transfer_function(*g.channel(ch), ts) * P
            radius.append(float(np.abs(closed_loop_poles(loop)).max()))
        u_r, psi_r, x0 = cases[direction]
        run = straight_line_run(PID(robot, g), robot, u_r, psi_r, x0, beats)
        traj, times, pose = run.trajectory, run.times, run.reference.pose(run.times)
        e_pos, e_psi = run.position_error, np.degrees(run.heading_error)
        fig, (ax_path, ax_pos, ax_psi) = new_figure("double", 1, 3)
        ax_path.plot(pose[:, 0], pose[:, 1], color=COLORS["reference"], label="reference")
        ax_path.plot(traj.x[:, 0], traj.x[:, 1], color=COLORS["pid"], label="PID")
        ax_path.plot(traj.x[0, 0], traj.x[0, 1], "D", color=COLORS["pid"], ms=5)
        ax_path.set(xlabel="X (m)", ylabel="Y (m)", aspect="equal", title=direction)
        ax_path.legend()
        ax_pos.plot(times, e_pos, color=COLORS["pid"])
        ax_pos.set(xlabel="t (s)", ylabel="position error (m)", ylim=(0, None),
                   title=f"distance loop: spectral radius {radius[0]:.3f}")  # fmt: skip
        ax_psi.plot(times, e_psi, color=COLORS["pid"])
        ax_psi.set(xlabel="t (s)", ylabel="orientation error (deg)", ylim=(0, None),
                   title=f"heading loop: spectral radius {radius[1]:.3f}")  # fmt: skip
        data = {"radius_distance": radius[0], "radius_heading": radius[1],
                "position_error_m": e_pos, "orientation_error_deg": e_psi}  # fmt: skip
        return fig, data

    return Explorer(figure, {
        "KP1": _gain_slider("K_P1", base.KP1, "rad/m"), "KI1": _gain_slider("K_I1", base.KI1, "rad/(m s)"),
        "KD1": _gain_slider("K_D1", base.KD1, "rad s/m"), "KP2": _gain_slider("K_P2", base.KP2, "rad/rad"),
        "KI2": _gain_slider("K_I2", base.KI2, "1/s"), "KD2": _gain_slider("K_D2", base.KD2, "s"),
        "direction": Choice("straight reference", "backward (paper's first segment)", tuple(cases)),
    }, "PID gains on the averaged model (one command per beat)")  # fmt: skip


# --- notebook 06: one short trial per controller on the plant ---------------------------------------
#: The references of :func:`trial_explorer` (and of ``fishlab live --reference``).
REFERENCES = ("paper", "circle", "figure_eight", "lawnmower")
SCALINGS = ("identified", "unit")


def make_reference(name: str):
    """A reference by name: ``paper``, ``circle``, ``figure_eight`` or ``lawnmower`` (defaults of
    ``data/experiment.toml``)."""
    from fishlab import reference as r

    makers = {"paper": r.paper_reference, "circle": r.circle_reference,
              "figure_eight": r.figure_eight_reference, "lawnmower": r.lawnmower_reference}  # fmt: skip
    if name not in makers:
        raise ValueError(f"reference must be one of {', '.join(makers)}; got {name!r}")
    return makers[name]()


def biased_robot(robot: RobotParams, gamma0_deg: float) -> RobotParams:
    """``robot`` with fin bias ``gamma_0`` (deg), its amplitude bound capped so that the servo
    stays in ``[0, servo_max]`` (``gamma_0 - gamma_A >= 0`` and ``gamma_0 + gamma_A <= servo_max``)."""
    g = math.radians(gamma0_deg)
    return robot.with_values(gamma0=g, amplitude_max=min(robot.amplitude_max, g, robot.servo_max - g))


def trial_explorer(robot: RobotParams, seed: int = 0) -> Explorer:
    """Notebook 06: reference, the backstepping controller's scaling (identified or K = 1), the
    fin bias ``gamma_0`` (deg, both controllers and the plant) and the duration (s); one trial
    per controller (:func:`fishlab.experiment.simulation.run_trial`, camera and observer in the
    loop, seed ``seed``). The identified scaling was fitted at ``gamma_0 = 45 deg`` only."""
    from fishlab.experiment.simulation import run_trial
    from fishlab.viz.figures import LABELS, draw_tank

    def figure(reference="paper", scaling="identified", gamma0_deg=45.0, duration=60.0):
        ref = make_reference(reference)
        T = min(float(duration), ref.duration)
        bot = biased_robot(robot, gamma0_deg)
        trials = {"backstepping": run_trial("backstepping", reference=ref, seed=seed, duration=T, robot=bot,
                                            scaling=scaling),
                  "pid": run_trial("pid", reference=ref, seed=seed, duration=T, robot=bot)}  # fmt: skip
        fig, (ax_tank, ax_pos, ax_psi) = new_figure("double", 1, 3)
        draw_tank(ax_tank)
        pose = ref.pose(np.linspace(0.0, T, 300))
        ax_tank.plot(pose[:, 0], pose[:, 1], color=COLORS["reference"], label="reference")
        data = {}
        for name, tr in trials.items():
            style = {"color": COLORS[name], "ls": "-" if name == "backstepping" else ":"}
            ax_tank.plot(tr.state[:, 0], tr.state[:, 1], label=LABELS[name], **style)
            ax_pos.plot(tr.t, tr.position_error(), label=LABELS[name], **style)
            ax_psi.plot(tr.t, np.degrees(tr.orientation_error()), label=LABELS[name], **style)
            data[name] = tr.metrics()
        ax_tank.set(xlabel="X (m)", ylabel="Y (m)", title=f"{reference}, seed {seed}")
        ax_tank.legend(fontsize=7, loc="upper left")
        note = ", K fitted at 45°" if scaling == "identified" and abs(gamma0_deg - 45.0) > 1e-9 else ""
        ax_pos.set(xlabel="t (s)", ylabel="position error (m)", ylim=(0, None),
                   title=f"backstepping scaling: {scaling}{note}")  # fmt: skip
        ax_psi.set(xlabel="t (s)", ylabel="angle error (deg)", ylim=(0, None),
                   title=f"γ₀ = {gamma0_deg:g}°, γ_A ≤ {math.degrees(bot.amplitude_max):.0f}°")  # fmt: skip
        ax_pos.legend()
        return fig, data

    return Explorer(figure, {
        "reference": Choice("reference", "paper", REFERENCES),
        "scaling": Choice("backstepping scaling K", "identified", SCALINGS),
        "gamma0_deg": Slider("γ₀ fin bias (deg)", 45.0, 30.0, 60.0, 5.0),
        "duration": Slider("duration (s)", 60.0, 20.0, 240.0, 10.0),
    }, "One trial per controller on the fin-resolved plant")  # fmt: skip


# --- notebook 08: yaw inertia ------------------------------------------------------------------------
def yaw_inertia_explorer(robot: RobotParams) -> Explorer:
    """Notebook 08: ``J3`` as a multiple of Table I's (log slider, through ``J_az``), the right
    fin's amplitude (deg) and ``zeta`` (log slider); the plant's within-beat yaw rate
    (:func:`fishlab.experiment.yaw.within_beat_yaw`) for Table I and for the chosen ``J3``,
    with their cycle means and the averaged model's (10) turn rate (K = 1, independent of ``J3``)."""
    from fishlab.experiment import yaw
    from fishlab.model import BeatPair
    from fishlab.scaling import averaged_equilibrium

    def figure(J3_factor=1.0, amplitude_deg=30.0, zeta=3.0):
        pair = BeatPair.single(robot, math.radians(amplitude_deg), zeta)
        base = yaw.within_beat_yaw(robot, pair)
        scaled = yaw.within_beat_yaw(yaw.robot_with_j3(robot, J3_factor), pair)
        omega_avg = float(averaged_equilibrium(robot, pair)[2])
        fig, ax = new_figure("double")
        ax.plot(base.t, base.omega, color=COLORS["plant"], lw=1.0,
                label=f"plant, Table I $J_3$ (mean {base.mean_omega:+.4f} rad/s)")  # fmt: skip
        ax.plot(scaled.t, scaled.omega, color=COLORS["identified"],
                label=f"plant, {J3_factor:.3g} x $J_3$ (mean {scaled.mean_omega:+.4f} rad/s)")  # fmt: skip
        ax.axhline(base.mean_omega, color=COLORS["plant"], ls="--", lw=0.8)
        ax.axhline(scaled.mean_omega, color=COLORS["identified"], ls="--", lw=0.8)
        ax.axhline(omega_avg, color=COLORS["averaged"], ls=":", lw=1.6, marker="o", markevery=0.1,
                   label=f"averaged model (10), K = 1 ({omega_avg:+.4f} rad/s)")  # fmt: skip
        ax.set(xlabel="time into the beat (s)", ylabel=r"$\omega_z$ (rad/s)",
               title=f"right fin γ_A = {amplitude_deg:g}°, ζ = {zeta:.3g}; dashed: cycle means")  # fmt: skip
        ax.legend(fontsize=7)
        data = {"mean_table_i": base.mean_omega, "mean_scaled": scaled.mean_omega, "averaged": omega_avg,
                "J3": scaled.J3}  # fmt: skip
        return fig, data

    return Explorer(figure, {
        "J3_factor": Slider("J₃ / J₃(Table I) (-), log scale", 1.0, 1.0, 30.0, log=True),
        "amplitude_deg": Slider("γ_A right fin amplitude (deg)", 30.0, 5.0, math.degrees(robot.amplitude_max),
                                1.0),
        "zeta": Slider("ζ power/recovery ratio (-), log scale", 3.0, robot.zeta_min, robot.zeta_max,
                       log=True),
    }, "Yaw rate within a beat vs yaw inertia J₃")  # fmt: skip
