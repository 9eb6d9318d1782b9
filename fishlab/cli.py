"""The ``fishlab`` command line: ``reproduce``, ``readme``, ``table1``, ``simulate``, ``trial``, ``sweep``,
``emulate``, ``live``, ``identify``, ``scaling``.

Every error names the flag it is about, in that flag's units, on one line (exit code 2). The robot
and scaling of every command come from ``--robot`` / ``--scaling`` (else ``FISHLAB_ROBOT`` /
``FISHLAB_SCALING``, else Table I and its identified scaling): :func:`fishlab.scaling.choose_robot`.
"""

from __future__ import annotations

import argparse
import math
import os
import sys
import time
from pathlib import Path

__all__ = ["UsageError", "build_parser", "main"]

DESCRIPTION = """\
fishlab: trajectory tracking control of a rowing pectoral fin-actuated robotic fish
(the paper's models, identification, backstepping and PID control, live sessions, figures).

Run 'fishlab COMMAND --help' for a command's options and their defaults."""

#: Longest run a command accepts, in s (a bound, so that a typo such as 1e12 is refused).
MAX_SIM_DURATION = 3600.0
MAX_LIVE_DURATION = 86400.0


class UsageError(ValueError):
    """A command-line value out of bounds; the message starts with the flag."""


class _Formatter(argparse.ArgumentDefaultsHelpFormatter, argparse.RawDescriptionHelpFormatter):
    """Shows defaults (not the meaningless "None"/"False"), keeps the description's layout."""

    def _get_help_string(self, action):
        if action.default in (None, False) or action.default is argparse.SUPPRESS or "%(default)" in (
            action.help or ""
        ):
            return action.help
        return super()._get_help_string(action)


# --- validation helpers ------------------------------------------------------------------------
def _bounded(flag: str, value: float, lo: float, hi: float, unit: str, lo_open: bool = False) -> float:
    """``value`` if finite and within ``[lo, hi]`` (``(lo, hi]`` with ``lo_open``), else UsageError."""
    ok = math.isfinite(value) and (value > lo if lo_open else value >= lo) and value <= hi
    if not ok:
        left = "(" if lo_open else "["
        raise UsageError(f"{flag} {value:g}: must be within {left}{lo:g}, {hi:g}] {unit}".rstrip())
    return value


def _duration(flag: str, value: float, hi: float) -> float:
    return _bounded(flag, value, 0.0, hi, "s", lo_open=True)


def _existing_file(flag: str, path) -> Path:
    p = Path(path)
    if not p.exists():
        raise UsageError(f"{flag} {path}: no such file")
    if not p.is_file():
        raise UsageError(f"{flag} {path}: not a file")
    return p


def _choice(args):
    """The robot and scaling of ``--robot``, ``--scaling`` and ``--allow-foreign-scaling``, else
    ``FISHLAB_ROBOT``, ``FISHLAB_SCALING`` and ``FISHLAB_ALLOW_FOREIGN_SCALING``, else Table I with
    its identified scaling (:func:`fishlab.scaling.choose_robot`)."""
    from fishlab.config import ParameterError
    from fishlab.scaling import ROBOT_ENV, SCALING_ENV, choose_robot

    robot, scaling = getattr(args, "robot", None), getattr(args, "scaling", None)
    if robot:
        _existing_file("--robot", robot)
    if scaling and scaling not in ("identified", "unit"):
        _existing_file("--scaling", scaling)
    try:
        return choose_robot(robot or None, scaling or None,
                            getattr(args, "allow_foreign_scaling", False) or None)  # fmt: skip
    except (ParameterError, ValueError, OSError, UnicodeDecodeError) as exc:
        flag = ("--robot " + robot) if robot else f"{ROBOT_ENV}={os.environ.get(ROBOT_ENV)}"
        if "scaling" in str(exc).split(":")[0] or (scaling and robot is None):
            flag = ("--scaling " + scaling) if scaling else f"{SCALING_ENV}={os.environ.get(SCALING_ENV)}"
        raise UsageError(f"{flag}: {exc}") from None


def _robot(args):
    """The robot of ``--robot FILE``, else ``FISHLAB_ROBOT``, else Table I (``data/robot.toml``)."""
    return _choice(args).robot


def _scaling_of(choice, flag_given: bool):
    """The controllers' scaling of a choice (refused, naming the flag or variable, when it was
    identified for another robot)."""
    from fishlab.scaling import ForeignScalingError

    try:
        return choice.scaling()
    except ForeignScalingError as exc:
        raise UsageError(f"{'--scaling' if flag_given else 'scaling'}: {exc}") from None


def _say_choice(choice) -> None:
    print(f"{choice.describe()}", flush=True)


def _add_robot_flags(p, scaling: bool = True, scaling_help: str | None = None) -> None:
    """``--robot`` and (with ``scaling``) ``--scaling``, ``--allow-foreign-scaling``."""
    p.add_argument("--robot", default=None,
                   help="robot TOML file (default: $FISHLAB_ROBOT, else data/robot.toml, Table I)")
    if scaling:
        p.add_argument("--scaling", default=None,
                       help=scaling_help or "backstepping's scaling functions: a scaling TOML file, "
                       "'unit' (K = 1) or 'identified' (data/scaling.toml, Table I's); default: "
                       "$FISHLAB_SCALING, else 'identified'. A file identified for another robot file is "
                       "refused")  # fmt: skip
        p.add_argument("--allow-foreign-scaling", action="store_true",
                       help="use a scaling file identified for another robot anyway")


def _key_option(args) -> tuple[bytes | None, Path | None]:
    """``--key-file``: the link key and its file; default the configured one
    (``$FISHLAB_LINK_KEY_FILE``, else ``[link] key_file`` of data/live.toml); ``none``: no key."""
    from fishlab.hardware.link import load_key
    from fishlab.hardware.live import LiveConfig

    if args.key_file is None:
        return LiveConfig.default().link_key()
    if args.key_file.strip().lower() == "none":
        return None, None
    return load_key(args.key_file), Path(args.key_file)


def _writable_folder(flag: str, path) -> Path:
    p = Path(path)
    if p.exists() and not p.is_dir():
        raise UsageError(f"{flag} {path}: exists and is not a folder")
    try:
        p.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise UsageError(f"{flag} {path}: cannot create the folder ({exc.strerror})") from None
    if not os.access(p, os.W_OK):
        raise UsageError(f"{flag} {path}: folder is not writable")
    return p


def _output_file(flag: str, path, suffixes: tuple[str, ...]) -> Path:
    p = Path(path)
    if p.suffix.lower() not in suffixes:
        raise UsageError(f"{flag} {path}: the file name must end in {' or '.join(suffixes)}")
    if p.exists() and p.is_dir():
        raise UsageError(f"{flag} {path}: is a folder")
    if not p.parent.is_dir():
        raise UsageError(f"{flag} {path}: folder {p.parent} does not exist")
    return p


def _check_beat_flags(robot, amp_flags, zeta: float) -> None:
    """Fin-beat flags in their units: amplitudes in deg within [0, gamma_A,max], zeta within the
    paper's [zeta_min, zeta_max]."""
    if not (math.isfinite(zeta) and robot.zeta_min - 1e-12 <= zeta <= robot.zeta_max + 1e-12):
        lo = f"{robot.zeta_min:.4g} (= 1/{1 / robot.zeta_min:g})"
        raise UsageError(f"--zeta {zeta:g}: must be within [{lo}, "
                         f"{robot.zeta_max:g}] (power-to-recovery ratio, dimensionless)")
    for flag, amp in amp_flags:
        _bounded(flag, amp, 0.0, math.degrees(robot.amplitude_max), "deg")


# --- subcommands -------------------------------------------------------------------------------
def _reproduce(args) -> int:
    from fishlab.reproduce import FailedCellsError, reproduce

    if args.stall_timeout is not None:
        _bounded("--stall-timeout", args.stall_timeout, 0.0, 86400.0, "s", lo_open=True)
    if args.fast and not args.results:
        from fishlab.config import results_root

        args.results = str(results_root() / "fast")  # never over the full run's results
    results = _writable_folder("--results", args.results) if args.results else None
    choice = _choice(args)  # FISHLAB_ROBOT / FISHLAB_SCALING: checked before any notebook runs
    _say_choice(choice)
    _compile_notice()  # the notebooks' kernels compile them on a first run
    start = time.perf_counter()
    try:
        summary = reproduce(results, only=args.only, stall_timeout=args.stall_timeout, fast=args.fast,
                            keep_going=args.keep_going, publish=not args.no_publish)  # fmt: skip
    except FailedCellsError as exc:  # --keep-going: every notebook ran; the summary lists the failures
        print(exc.summary.read_text())
        print(f"fishlab reproduce: {exc}", file=sys.stderr)
        return 1
    except RuntimeError as exc:  # a failing or stalled notebook: the whole message (cell, traceback)
        print(f"fishlab reproduce: {exc}", file=sys.stderr)
        return 2
    print(summary.read_text())
    print(f"wrote {summary.parent} in {time.perf_counter() - start:.1f} s")
    return 0


def _readme(args) -> int:
    from fishlab import publish as pub
    from fishlab.config import results_root

    results = Path(args.results) if args.results else results_root()
    try:
        written = pub.publish(results, draft=args.draft)
    except (pub.PublishRefusedError, ValueError) as exc:
        print(f"fishlab readme: {exc}", file=sys.stderr)
        return 2
    for path in written:
        print(f"wrote {path}")
    return 0


def _table1(args) -> int:
    from fishlab.viz.tables import table1_markdown

    print(table1_markdown(_robot(args)))
    return 0


def _simulate(args) -> int:
    """Open-loop run for fixed fin beats on the plant (or the averaged model with the scaling);
    prints the final state with units and the run time."""
    from fishlab.model import BeatPair, simulate_averaged, simulate_plant

    choice = _choice(args)
    robot = choice.robot
    if args.model == "plant" and (args.scaling or args.allow_foreign_scaling):
        raise UsageError("--scaling: applies to --model averaged (the plant has no scaling functions)")
    _duration("--duration", args.duration, MAX_SIM_DURATION)
    _check_beat_flags(robot, (("--amp-right-deg", args.amp_right_deg), ("--amp-left-deg", args.amp_left_deg)),
                      args.zeta)  # fmt: skip
    right = robot.beat(math.radians(args.amp_right_deg), args.zeta)
    left = robot.beat(math.radians(args.amp_left_deg), args.zeta)
    for beat, name in ((right, "--amp-right-deg"), (left, "--amp-left-deg")):
        robot.check_beat(beat, name)
    beats = [BeatPair(right, left)] * math.ceil(args.duration / robot.period)
    _compile_notice(KERNELS[:1])
    if args.model == "averaged":
        scaling = _scaling_of(choice, bool(args.scaling))
        print(f"{choice.describe()}; averaged model (10)")
    else:
        print(f"{choice.describe().split(';')[0]}; fin-resolved plant (7)")
    start = time.perf_counter()
    if args.model == "averaged":
        traj = simulate_averaged(robot, beats, [0.0] * 6, scaling=scaling)
    else:
        traj = simulate_plant(robot, beats, [0.0] * 6)
    elapsed = time.perf_counter() - start
    X, Y, psi, vx, vy, wz = traj.final
    print(f"after t = {traj.t[-1]:.1f} s, from rest at the origin heading along +X:")
    print(f"  position  X = {X:.4f} m, Y = {Y:.4f} m; heading psi = {math.degrees(psi):.2f} deg")
    print(f"  velocity  v_cx = {vx:.4f} m/s (surge), v_cy = {vy:.4f} m/s (sway), "
          f"omega_z = {wz:.4f} rad/s (body frame, at this instant of the beat)")  # fmt: skip
    print(f"simulated {traj.t[-1]:.0f} s in {elapsed:.3f} s ({traj.t[-1] / elapsed:.0f}x real time)")
    return 0


#: Units of the metrics ``fishlab trial`` prints (every key of :meth:`fishlab.sim.Trial.metrics`).
METRIC_UNITS = {
    "position_error_m": ("position error, time mean", "m"),
    "position_error_std_m": ("position error, std over time", "m"),
    "orientation_error_deg": ("orientation error, time mean", "deg"),
    "orientation_error_std_deg": ("orientation error, std over time", "deg"),
    "effort": ("control effort, int (gamma_AR + gamma_AL) dt", "rad s"),
    "solve_time_s": ("median control-step time", "s"),
    "steady_state_orientation_error_deg": ("orientation error, mean over the last {window:g} s", "deg"),
    "fins_at_bound_fraction": ("fraction of steps with a fin at gamma_A,max", "-"),
    "wall_contact_s": ("time in contact with the tank walls", "s"),
}


def _trial(args) -> int:
    """One closed-loop trial of the section IV-B experiment; prints the metrics of Figs. 5-8."""
    import warnings

    from fishlab.experiment.simulation import run_trial

    choice = _choice(args)
    if args.duration is not None:
        _duration("--duration", args.duration, MAX_SIM_DURATION)
    csv = _output_file("--save-csv", args.save_csv, (".csv",)) if args.save_csv else None
    plot = _output_file("--plot", args.plot, (".png", ".pdf", ".svg")) if args.plot else None
    scaling = _scaling_of(choice, bool(args.scaling)) if args.controller == "backstepping" else None
    _say_choice(choice)
    _compile_notice()
    start = time.perf_counter()
    trial = run_trial(args.controller, seed=args.seed, duration=args.duration, robot=choice.robot,
                      scaling=scaling)  # fmt: skip
    elapsed = time.perf_counter() - start
    with warnings.catch_warnings(record=True) as caught:  # a metric whose window does not fit: said below
        warnings.simplefilter("always")
        metrics = trial.metrics()
    for key, value in metrics.items():
        what, unit = METRIC_UNITS[key]
        print(f"{key:36s} {value:12.6g} {unit:6s} {what.format(window=trial.steady_state_window)}")
    for w in {str(w.message) for w in caught}:
        print(f"note: {w}")
    print(f"{args.controller} trial (seed {args.seed}, {trial.duration:g} s) simulated in {elapsed:.2f} s")
    if csv is not None:
        _save_trial_csv(trial, csv)
        print(f"trajectory: {csv}")
    if plot is not None:
        _save_trial_plot(trial, plot)
        print(f"plot: {plot}")
    return 0


def _save_trial_csv(trial, path: Path) -> None:
    """The trial's true state and reference at every sample (SI units, radians)."""
    import numpy as np

    ref = trial.reference_pose
    columns = ["t_s", "X_m", "Y_m", "psi_rad", "vx_m_per_s", "vy_m_per_s", "omega_rad_per_s",
               "X_ref_m", "Y_ref_m", "psi_ref_rad", "position_error_m", "orientation_error_rad"]  # fmt: skip
    table = np.column_stack([trial.t, trial.state, ref, trial.position_error(), trial.orientation_error()])
    np.savetxt(path, table, delimiter=",", header=",".join(columns), comments="", fmt="%.9g")


def _save_trial_plot(trial, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import numpy as np

    from fishlab.viz.figures import LABELS, plot_tank_trial
    from fishlab.viz.style import new_figure, use_style

    use_style()
    fig, (ax_tank, ax_pos, ax_psi) = new_figure("double", 1, 3)
    plot_tank_trial(ax_tank, trial)
    ax_tank.legend(loc="upper left", fontsize=6)
    name = LABELS.get(trial.controller, trial.controller)
    ax_tank.set_title(f"{name}, seed {trial.seed}")
    ax_pos.plot(trial.t, trial.position_error())
    ax_pos.set(xlabel="time (s)", ylabel="position error (m)", ylim=(0, None))
    ax_psi.plot(trial.t, np.degrees(trial.orientation_error()))
    ax_psi.set(xlabel="time (s)", ylabel="angle error (deg)", ylim=(0, None))
    fig.savefig(path)


def _emulate(args) -> int:
    """A virtual robot on a pseudo-terminal: prints the port, serves it until Ctrl-C, SIGTERM,
    SIGHUP or the end of --duration, then one closing line ("ended: ...")."""
    from fishlab.hardware.emulator import RealClock, RobotEmulator

    robot = _robot(args)
    if args.duration is not None:
        _duration("--duration", args.duration, MAX_LIVE_DURATION)
    _bounded("--status-every", args.status_every, 0.0, 3600.0, "s", lo_open=True)
    state0 = [args.x, args.y, math.radians(args.psi_deg), 0.0, 0.0, 0.0]
    key, key_file = _key_option(args)
    signals = _StopSignals()
    reason, served, st, sent = "interrupted", 0.0, None, 0
    with signals:
        try:
            with RobotEmulator(robot, RealClock(), state0=state0, key=key).start() as emu:
                reason, served = _serve_emulator(emu, args, key_file)
                st, sent = emu.firmware.status(), emu.status_frames_sent
        except KeyboardInterrupt:
            reason = "interrupted"
        except _Signalled as exc:
            reason = f"interrupted by {exc.name}"
    if st is None:
        print(f"ended: {reason} while the emulator started; emulator closed", flush=True)
    else:
        print(f"ended: {reason} after {served:.1f} s; the robot obeyed {st['accepted']} frames "
              f"({st['rejected']} refused, {st['stale']} stale, {st['crc_errors']} crc errors, "
              f"{st['malformed']} malformed, {st['auth_failures']} failing authentication) and sent {sent} "
              "status frames; emulator closed", flush=True)  # fmt: skip
    signals.end_by_signal()  # SIGTERM/SIGHUP: the process now ends by it, as it would have
    return 0


def _serve_emulator(emu, args, key_file) -> tuple[str, float]:
    """Print the port and a status line every --status-every s until --duration or a stop;
    returns (why it ended, s served)."""
    print(f"robot emulator on {emu.port}", flush=True)
    mode = f"authenticated with the link key {key_file}" if emu.authenticated else "unauthenticated"
    print(f"radio link only: connect with fishlab.link.RobotLink({emu.port!r}); Ctrl-C stops.\n"
          "Its rendered camera lives in this process, so another process cannot close the loop "
          "around it:\nfor a live session with the emulated robot and its camera run `fishlab live` "
          f"(no --port; it starts its own emulator). Firmware core: {emu.core}; frames {mode}.",
          flush=True)  # fmt: skip
    started = time.monotonic()
    end = None if args.duration is None else started + args.duration
    try:
        while end is None or time.monotonic() < end:
            time.sleep(args.status_every if end is None else max(0.0, min(args.status_every,
                                                                          end - time.monotonic())))
            p, fins, st = emu.pose(), emu.fins, emu.decoder.stats
            print(f"t = {emu.clock.now():7.1f} s  X = {p.x:.3f} m  Y = {p.y:.3f} m  "
                  f"psi = {math.degrees(p.psi):7.2f} deg  fins "
                  f"{math.degrees(fins.right.gammaA):4.1f}/{math.degrees(fins.left.gammaA):4.1f} deg  "
                  f"frames {st.frames}  crc errors {st.crc_errors}  rejected {emu.rejected}",
                  flush=True)  # fmt: skip
    except KeyboardInterrupt:
        return "interrupted", time.monotonic() - started
    except _Signalled as exc:
        return f"interrupted by {exc.name}", time.monotonic() - started
    return "duration reached", time.monotonic() - started


class _Signalled(BaseException):
    """SIGTERM or SIGHUP arrived while a command was serving (see :class:`_StopSignals`)."""

    def __init__(self, signum: int):
        import signal

        super().__init__(signum)
        self.signum = signum
        self.name = signal.Signals(signum).name


class _StopSignals:
    """SIGTERM and SIGHUP end a long-running command as Ctrl-C does, closing line included.

    Within the ``with`` block (main thread only) the first of them raises :class:`_Signalled`
    (``raising=True``, ``fishlab emulate``) or is recorded (``raising=False``: ``fishlab live``,
    whose session installs its own handlers for its run and hands the signal on to these when
    it has stopped the fins); a second one ends the process at once. After the closing line,
    :meth:`end_by_signal` ends the process by the signal that came, with its default action, so
    that a parent sees what it sent. A signal ignored before (``nohup``) stays ignored.
    """

    def __init__(self, raising: bool = True, on_signal=None):
        self.raising = raising
        self.on_signal = on_signal
        self.received: int | None = None
        self._previous: dict = {}

    def __enter__(self):
        import signal
        import threading

        if threading.current_thread() is not threading.main_thread():
            return self
        for name in ("SIGTERM", "SIGHUP"):
            sig = getattr(signal, name, None)
            if sig is None or signal.getsignal(sig) in (signal.SIG_IGN, None):
                continue
            self._previous[sig] = signal.signal(sig, self._handle)
        return self

    def _handle(self, signum, frame) -> None:
        import signal

        if self.received is not None:  # a second one: end now
            signal.signal(signum, signal.SIG_DFL)
            signal.raise_signal(signum)
        self.received = signum
        if self.on_signal is not None:
            self.on_signal()
        if self.raising:
            raise _Signalled(signum)

    def __exit__(self, *exc) -> None:
        import signal

        for sig, previous in self._previous.items():
            signal.signal(sig, previous)
        self._previous = {}

    def end_by_signal(self) -> None:
        """End the process by the signal that came (default action), if one did."""
        import signal

        if self.received is None:
            return
        sys.stdout.flush()
        sys.stderr.flush()
        signal.signal(self.received, signal.SIG_DFL)
        signal.raise_signal(self.received)


class _PacedClock:
    """A simulated clock that the session advances frame by frame (every frame processed, no
    frame dropped), paced to run at most ``speed`` times faster than the wall clock. When the
    computer cannot keep up, the session runs slower than asked (reported at the end)."""

    def __init__(self, speed: float):
        from fishlab.hardware.emulator import SimClock

        self._sim = SimClock()
        self.speed = float(speed)
        self._wall0 = time.monotonic()

    def now(self) -> float:
        return self._sim.now()

    def advance(self, seconds: float) -> float:
        return self._sim.advance(seconds)

    def sleep(self, seconds: float) -> None:
        self._sim.sleep(seconds)
        ahead = self._sim.now() / self.speed - (time.monotonic() - self._wall0)
        if ahead > 0:
            time.sleep(ahead)

    def achieved_speed(self) -> float:
        wall = time.monotonic() - self._wall0
        return self._sim.now() / wall if wall > 0 else math.inf


def _camera(args):
    """``--camera``: None (the emulator's rendered camera) or a VideoCamera (index or file)."""
    choice = args.camera if args.camera is not None else ("0" if args.port else "emulator")
    if args.camera_file and not args.port:
        raise UsageError(f"--camera-file {args.camera_file}: calibrates a real camera (with --port); the "
                         "emulator renders its own, calibrated camera")  # fmt: skip
    if choice == "emulator":
        if args.port:
            raise UsageError(
                "--camera emulator: needs the built-in emulator (no --port). A robot emulated by "
                "`fishlab emulate` runs in another process, whose rendered camera this process cannot "
                "see; run `fishlab live` without --port for an emulated session"
            )
        return None
    if not args.port:
        raise UsageError(f"--camera {choice}: a camera index or video file needs a real robot (--port); "
                         "the emulator renders its own camera")  # fmt: skip
    from fishlab.hardware.camera import VideoCamera

    source = int(choice) if choice.isdigit() else str(_existing_file("--camera", choice))
    try:
        camera = VideoCamera(source)
    except ValueError:
        what = "camera index" if isinstance(source, int) else "video file"
        raise UsageError(f"--camera {choice}: cannot open this {what}") from None
    if args.camera_file:
        from fishlab.calibration import CameraCalibration
        from fishlab.config import ParameterError

        try:
            camera.calibration = CameraCalibration.load(_existing_file("--camera-file", args.camera_file))
        except ParameterError as exc:
            raise UsageError(f"--camera-file {args.camera_file}: {exc}") from None
    return camera


def _live(args) -> int:
    """A live tracking session: the real robot with --port or FISHLAB_HARDWARE=1, else the emulator.

    SIGTERM and SIGHUP end it as Ctrl-C does: the fins stopped, the port and log closed, the
    closing line ("ended: ...") printed; then the process ends by the signal.
    ``--controller identification`` records the identification protocol (section IV-A) instead.
    """
    choice = _choice(args)
    robot = choice.robot
    protocol = None
    if args.controller == "identification":
        from fishlab.control.protocol import IdentificationProtocol
        from fishlab.identification.design import IdentificationDesign

        if args.scaling or args.allow_foreign_scaling:
            raise UsageError("--scaling: the identification protocol is open loop (no scaling functions)")
        design = IdentificationDesign.default()
        protocol = IdentificationProtocol(robot, design.shortened() if args.short_protocol else design)
        if args.duration is None:
            args.duration = protocol.duration + 2.0  # the last coast logged in full
    elif args.short_protocol:
        raise UsageError("--short-protocol: applies to --controller identification")
    if args.duration is None:
        args.duration = 60.0
    _duration("--duration", args.duration, MAX_LIVE_DURATION)
    _bounded("--speed", args.speed, 0.0, 1000.0, "x real time", lo_open=True)
    if args.port and args.speed != 1.0:
        raise UsageError(f"--speed {args.speed:g}: applies to the emulator only "
                         "(a real robot runs in real time)")
    if args.port and args.fast:
        raise UsageError("--fast: applies to the emulator only (a real robot runs in real time)")
    log_root = _writable_folder("--log-root", args.log_root) if args.log_root else None
    scaling = _scaling_of(choice, bool(args.scaling)) if args.controller == "backstepping" else None
    camera = _camera(args)
    holder: dict = {}
    signals = _StopSignals(on_signal=lambda: holder["session"].stop() if "session" in holder else None)
    with signals:
        try:
            result, clock = _run_live(args, choice, protocol, log_root, scaling, camera, holder, signals)
        except _Signalled as exc:  # while setting up, before the session ran
            print(f"ended: interrupted by {exc.name} before the session started; no frame sent", flush=True)
            result = None
    if result is not None:
        err = result.position_error()
        missed = sum(n for _, n in result.skipped_steps)
        print(f"ended: {result.reason}; {result.frames_summary()}; {result.sent} commands sent, "
              f"{len(result.steps)} control steps ({len(result.late_steps)} late, {missed} missed); "
              f"log: {result.log_dir}")  # fmt: skip
        if protocol is not None and result.log_dir is not None:
            print(f"identify it with: fishlab identify --session {result.log_dir} "
                  f"--robot {choice.robot_file} --out my_robot_identified.toml")  # fmt: skip
        elif len(err):
            print(f"position error: mean {err.mean():.3f} m, final {err[-1]:.3f} m")
        if isinstance(clock, _PacedClock) and clock.achieved_speed() < 0.9 * args.speed:
            print(f"note: the computer kept up {clock.achieved_speed():.2g}x real time (asked --speed "
                  f"{args.speed:g}); every frame was still processed, the session just took "
                  "longer")  # fmt: skip
    signals.end_by_signal()
    return 0 if result is not None and result.reason == "completed" else 1


def _run_live(args, choice, protocol, log_root, scaling, camera, holder, signals):
    """Build the session of ``fishlab live`` and run it; returns (result, clock)."""
    from fishlab.hardware.live import Session
    from fishlab.viz.explorers import make_reference
    from fishlab.viz.live_view import StatusLine

    reference = make_reference(args.reference)
    clock = None
    if not args.port:
        clock = None if args.fast else _PacedClock(args.speed)

    def view(ref, tank_size):
        holder["status"] = StatusLine(ref, tank_size, link_stats=lambda: _link_stats(holder.get("session")),
                                      duration=args.duration)  # fmt: skip
        return holder["status"]

    key, key_file = _key_option(args)
    session = Session(controller=protocol or args.controller, reference=reference, port=args.port,
                      camera=camera, robot=choice.robot, scaling=scaling, clock=clock,
                      realtime=True if args.port else False, log_root=log_root, view=view,
                      key=key)  # fmt: skip
    holder["session"] = session
    mode = "robot on " + args.port if args.port else ("emulator, simulated clock" if args.fast
                                                      else f"emulator at {args.speed:g}x real time")
    mode += f", authenticated frames (link key {key_file})" if key is not None else ""
    what = (f"identification protocol ({len(protocol.schedule)} beats)" if protocol
            else f"{args.controller}, reference {args.reference}")  # fmt: skip
    print(f"fishlab live: {mode}, {what}, {args.duration:g} s", flush=True)
    print(choice.describe() if args.controller == "backstepping" else choice.describe().split(";")[0],
          flush=True)  # fmt: skip
    _compile_notice()
    # from here a signal is only recorded: the session installs its own handlers for its run, stops
    # the fins and the loop on SIGTERM/SIGHUP, then hands the signal on to these
    signals.raising = False
    if signals.received is not None:
        raise _Signalled(signals.received)
    try:
        return session.run(args.duration), clock
    finally:
        if "status" in holder:
            holder["status"].close()


def _link_stats(session) -> dict:
    emu = getattr(session, "emulator", None)
    if emu is None:
        return {}
    st = emu.decoder.stats
    return {"robot frames": st.frames, "crc errors": st.crc_errors}


_SWEEP_EXAMPLE = """\
example spec (data/sweeps/example.toml):

  [sweep]
  name = "example"                    # the cache folder results/sweeps/example/
  controllers = ["backstepping", "pid"]
  seeds = [0, 1]
  duration = 60.0                     # s; any other TrialSpec field may be fixed here too:
  scaling = "unit"                    # reference, scaling, gamma0_deg, plant, robot = {...}, loop = {...}
  loop = {walls = true}               # LoopOptions fields (base = "paper_literal" for the earlier loop)

  [axes]                              # every combination x seeds x controllers
  "robot.body.added_inertia" = [-2.7e-5, -2.0e-3]   # kg m^2, data/robot.toml entries by "section.key"
  gamma0_deg = [45.0, 60.0]

  fishlab sweep data/sweeps/example.toml                       # a local dask cluster, one worker per core
  fishlab sweep spec.toml --scheduler tcp://host:8786          # a running dask cluster
  fishlab sweep spec.toml --scheduler serial --out /tmp/sweep  # in this process, cache in /tmp/sweep
  fishlab sweep spec.toml --robot my_robot.toml --scaling my_scaling.toml   # your own robot

A gamma0_deg whose fin would leave the servo range with the robot's amplitude bound is refused (lower
robot."fin_beat.amplitude_max_deg" with it). Trials shorter than the 40 s steady-state window show
"-" for the steady angle.
"""


def _sweep(args) -> int:
    """A grid of trials (fishlab.sweep) on dask: progress bar, then a summary table of the means."""
    from fishlab.experiment.sweep import SUMMARY_KEYS, default_cache_dir, load_sweep, run_sweep, summarise

    choice = _choice(args)
    _say_choice(choice)
    with _Chosen(choice):  # the specs record the chosen files when they are made; the workers inherit
        name, specs = load_sweep(args.spec)
        out = args.out if args.out else default_cache_dir(name)
        _compile_notice()
        rows = run_sweep(specs, scheduler=args.scheduler, cache=out, name=name, progress=True)
    summary = summarise(rows)
    fields = [k for k in summary[0] if k not in ("trials", "errors", *SUMMARY_KEYS)]  # the specs' fields
    fixed = [k for k in fields if k != "controller" and len({repr(e[k]) for e in summary}) == 1]
    shown = [k for k in fields if k not in fixed]

    def cell(value) -> str:
        if isinstance(value, dict):
            return ", ".join(f"{k}={cell(v)}" for k, v in value.items()) or "-"
        return "-" if value is None else f"{value:g}" if isinstance(value, float) else str(value)

    columns = [*shown, "trials", "errors", "position (m)", "angle (deg)", "steady angle (deg)",
               "effort (rad s)", "fins at bound", "wall contact (s)", "s/trial"]  # fmt: skip

    def steady(value) -> str:
        return f"{value:.1f}" if math.isfinite(value) else "-"

    table = [[cell(e[k]) for k in shown] + [str(e["trials"]), str(e["errors"]),
              f"{e['position_error_m']:.3f}", f"{e['orientation_error_deg']:.1f}",
              steady(e["steady_state_orientation_error_deg"]), f"{e['effort']:.1f}",
              f"{100 * e['fins_at_bound_fraction']:.0f} %", f"{e['wall_contact_s']:.1f}",
              f"{e['wall_time_s']:.2f}"] for e in summary]  # fmt: skip
    widths = [max(len(c), *(len(r[i]) for r in table)) for i, c in enumerate(columns)]
    for line in [columns, *table]:
        print("  ".join(c.ljust(w) for c, w in zip(line, widths, strict=True)).rstrip())
    errors = [r for r in rows if r["error"]]
    for r in errors[:5]:
        print(f"error: {r['controller']} seed {r['seed']}: {r['error']}")
    common = "; ".join(f"{k} {cell(summary[0][k])}" for k in fixed)
    print(f"sweep {rows.name}: {len(rows)} trials ({rows.executed} run now, {rows.cached} from the cache, "
          f"{len(errors)} failed); rows in {rows.cache_dir}/trials.jsonl")  # fmt: skip
    print(f"the same for all: {common}")
    if rows.damaged_lines:
        lines = "line" if rows.damaged_lines == 1 else "lines"
        print(f"cache: {rows.damaged_lines} damaged {lines} of {rows.cache_dir}/trials.jsonl skipped; "
              f"{rows.rerun_damaged} trial{'' if rows.rerun_damaged == 1 else 's'} of this sweep run again "
              "for it (a line whose key is unreadable cannot be matched to its trial)")  # fmt: skip
    ran = [e for e in summary if e["trials"] > e["errors"]]
    if any(not math.isfinite(e["steady_state_orientation_error_deg"]) for e in ran):
        from fishlab.settings import experiment_config

        print(f"steady angle '-': the trials are shorter than the steady-state window "
              f"({experiment_config().steady_state_window:g} s, [metrics] steady_state_window of "
              "data/experiment.toml), so it is not defined")  # fmt: skip
    return 1 if errors else 0


class _Chosen:
    """Within the block, ``FISHLAB_ROBOT``/``FISHLAB_SCALING``/``FISHLAB_ALLOW_FOREIGN_SCALING`` are
    the choice's (restored after): what the flags chose reaches the specs and a local cluster's
    workers."""

    def __init__(self, choice):
        self.env = choice.environment()
        self.saved: dict = {}

    def __enter__(self):
        from fishlab.scaling import FOREIGN_ENV

        self.saved = {k: os.environ.get(k) for k in (*self.env, FOREIGN_ENV)}
        os.environ.pop(FOREIGN_ENV, None)
        os.environ.update(self.env)
        return self

    def __exit__(self, *exc):
        for key, value in self.saved.items():
            if value is None:
                os.environ.pop(key, None)
            else:
                os.environ[key] = value
        return False


def _add_sweep_parser(sub) -> None:
    p = sub.add_parser("sweep", help="a grid of closed-loop trials on dask (local cluster or --scheduler)",
                       description="Run a grid of closed-loop trials (fishlab.sweep) on a dask cluster, "
                       "cached and resumable: a re-run skips the trials already in the cache folder. "
                       "Exit status 1 when a trial raised (its row holds the error), 2 on a bad spec file.",
                       epilog=_SWEEP_EXAMPLE,
                       formatter_class=argparse.RawDescriptionHelpFormatter)  # fmt: skip
    p.add_argument("spec", help="the sweep's TOML file (grid: [sweep] and [axes])")
    p.add_argument("--scheduler", default=None,
                   help="dask scheduler address (tcp://host:8786) or 'serial' (default: a local cluster, "
                   "one worker per core)")  # fmt: skip
    p.add_argument("--out", default=None, help="cache folder (default: results/sweeps/<name>/)")
    p.add_argument("--robot", default=None,
                   help="the robot file every trial's overrides apply to (default: $FISHLAB_ROBOT, else "
                        "data/robot.toml, Table I)")  # fmt: skip
    p.add_argument("--scaling", default=None,
                   help="what scaling = 'identified' means for the trials: a scaling TOML file, 'unit' or "
                        "'identified' (default: $FISHLAB_SCALING, else data/scaling.toml); refused when "
                        "identified for another robot file")  # fmt: skip
    p.add_argument("--allow-foreign-scaling", action="store_true",
                   help="use a scaling file identified for another robot anyway")
    p.set_defaults(func=_sweep)


_KEY_HELP = ("link key file: authenticated frames (firmware/PROTOCOL.md); 'none': unauthenticated "
             "(default: $FISHLAB_LINK_KEY_FILE, else [link] key_file of data/live.toml)")
def _identify(args) -> int:
    """``fishlab identify ...``: :mod:`fishlab.identification.cli` (imported only when used)."""
    from fishlab.identification import cli

    parser = cli.build_parser(prog="fishlab identify")
    return cli.run(parser.parse_args(args.rest), parser, args.rest)


def _scaling_command(args) -> int:
    """``fishlab scaling ...``: :mod:`fishlab.scaling.cli` (imported only when used)."""
    from fishlab.scaling import cli

    parser = cli.build_parser(prog="fishlab scaling")
    parsed = parser.parse_args(args.rest)
    _compile_notice(KERNELS[:1])
    return cli.run(parsed, parser)


#: The entry kernels a closed-loop run compiles (module, dispatcher): the plant, the allocation, the
#: observer. Their numba cache index tells whether a run will compile them first.
KERNELS = (("fishlab.model", "_plant_beat"), ("fishlab.control.allocation.kernels", "fast_solve"),
           ("fishlab.identification.observer", "_advance_kernel"))  # fmt: skip


def kernels_cached(kernels=KERNELS) -> bool:
    """Whether numba's on-disk cache holds compiled code for every kernel of ``kernels`` (its index
    file exists and matches the source file's time stamp and size, as numba checks it when
    loading); True when that cannot be told (no warning is better than a wrong one)."""
    import importlib

    try:
        for module, name in kernels:
            dispatcher = getattr(importlib.import_module(module), name)
            if not dispatcher._cache._cache_file._load_index():  # numba's own check (private API)
                return False
    except Exception:
        return True
    return True


def _compile_notice(kernels=KERNELS) -> None:
    """Say so on stderr when the numba kernels are not in the cache yet (a first run compiles
    them: about a minute on an idle 2-core machine, several on a loaded one; later runs load
    them in a second)."""
    if not kernels_cached(kernels):
        print("fishlab: first run: compiling the numba kernels into the cache (about 40 s on an idle "
              "2-core machine, several minutes on a loaded one; only once, later runs start at once) ...",
              file=sys.stderr, flush=True)  # fmt: skip


# --- the parser --------------------------------------------------------------------------------
def build_parser() -> argparse.ArgumentParser:
    """The argument parser of the ``fishlab`` command."""
    version = sys.modules["fishlab"].__version__  # the package root, already imported with fishlab.cli

    parser = argparse.ArgumentParser(prog="fishlab", description=DESCRIPTION, formatter_class=_Formatter)
    parser.add_argument("--version", action="version", version=f"fishlab {version}")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")

    def command(name, help_text):
        return sub.add_parser(name, help=help_text, description=help_text, formatter_class=_Formatter)

    p = command("reproduce", "execute every notebook headless into results/ (figures, summary.md)")
    p.add_argument("--results", default=None,
                   help="output folder (default: $FISHLAB_RESULTS, else <repository>/results; with --fast "
                        "its subfolder fast/)")  # fmt: skip
    p.add_argument("--fast", action="store_true",
                   help="shortened horizons (FISHLAB_FAST=1, as the tests run the notebooks): minutes, "
                        "not the reproduction's numbers")  # fmt: skip
    p.add_argument("--keep-going", action="store_true",
                   help="a failing cell (on your own robot: a claim that does not hold for it) does not stop "
                        "the run; summary.md lists the failed cells, exit status 1")  # fmt: skip
    p.add_argument("--only", nargs="*", default=None, help="run only notebooks whose names contain these")
    p.add_argument("--stall-timeout", type=float, default=None,
                   help="s without output and without kernel CPU use before a notebook counts as "
                        "stalled (default: 600)")  # fmt: skip
    p.add_argument("--no-publish", action="store_true",
                   help="leave README.md's results, docs/figures/ and docs/results/manifest.json alone even "
                        "after a full run on Table I's robot (default: update them then)")  # fmt: skip
    p.set_defaults(func=_reproduce)

    p = command("readme", "update README.md's results blocks, docs/figures/ and docs/results/manifest.json "
                "from a finished `fishlab reproduce` run (reproduce does this itself after a full run)")
    p.add_argument("--results", default=None, help="the run's folder (default: <repository>/results)")
    p.add_argument("--draft", action="store_true",
                   help="accept a FISHLAB_FAST run or one of only some notebooks (for developing; the record "
                        "says so and the tests fail until a full run)")  # fmt: skip
    p.set_defaults(func=_readme)

    p = command("table1", "print Table I and the derived constants")
    _add_robot_flags(p, scaling=False)
    p.set_defaults(func=_table1)

    p = command("simulate", "open-loop run with fixed fin beats (the plant, or the averaged model)")
    _add_robot_flags(p, scaling_help="the averaged model's scaling functions (--model averaged): a scaling "
                     "TOML file, 'unit' (K = 1) or 'identified'; default: $FISHLAB_SCALING, else "
                     "'identified'")  # fmt: skip
    p.add_argument("--model", choices=("plant", "averaged"), default="plant",
                   help="the fin-resolved plant (7) or the averaged model (10) with the scaling")
    p.add_argument("--amp-right-deg", type=float, default=30.0, help="right fin amplitude gamma_AR (deg)")
    p.add_argument("--amp-left-deg", type=float, default=30.0, help="left fin amplitude gamma_AL (deg)")
    p.add_argument("--zeta", type=float, default=3.0, help="power-to-recovery ratio zeta_f of both fins (-)")
    p.add_argument("--duration", type=float, default=60.0, help="simulated time (s)")
    p.set_defaults(func=_simulate)

    p = command("trial", "one closed-loop trial of the paper's experiment (section IV-B)")
    p.add_argument("controller", choices=("backstepping", "pid"))
    p.add_argument("--seed", type=int, default=0, help="initial condition and camera noise seed")
    p.add_argument("--duration", type=float, default=None, help="s (default: data/experiment.toml)")
    _add_robot_flags(p)
    p.add_argument("--save-csv", default=None, metavar="PATH", help="write the trajectory as CSV (SI units)")
    p.add_argument("--plot", default=None, metavar="PATH", help="save a plot (.png, .pdf or .svg)")
    p.set_defaults(func=_trial)

    _add_sweep_parser(sub)

    p = command("emulate", "a virtual robot behind a pseudo-terminal (radio link only; prints the port)")
    _add_robot_flags(p, scaling=False)
    p.add_argument("--x", type=float, default=1.15, help="initial X in the tank (m)")
    p.add_argument("--y", type=float, default=0.6, help="initial Y in the tank (m)")
    p.add_argument("--psi-deg", type=float, default=0.0, help="initial heading (deg)")
    p.add_argument("--duration", type=float, default=None, help="seconds to serve (default: until Ctrl-C)")
    p.add_argument("--status-every", type=float, default=1.0, help="seconds between status lines")
    p.add_argument("--key-file", default=None, help=_KEY_HELP)
    p.set_defaults(func=_emulate)

    p = command("live", "live tracking session (real robot with --port, else the built-in emulator)")
    p.add_argument("--port", default=None, help="robot's serial port / pyserial URL (default: the emulator)")
    p.add_argument("--camera", default=None,
                   help="camera index, video file, or 'emulator' (default: 'emulator' without --port, "
                        "camera 0 with --port)")  # fmt: skip
    p.add_argument("--camera-file", default=None,
                   help="with --port: the camera file of your camera (fishlab.calibration.save_camera_file; "
                        "default data/camera.toml)")  # fmt: skip
    p.add_argument("--controller", choices=("backstepping", "pid", "identification"), default="backstepping",
                   help="outer-loop controller, or 'identification': record the identification protocol "
                        "of section IV-A (open loop) for `fishlab identify`")  # fmt: skip
    p.add_argument("--short-protocol", action="store_true",
                   help="with --controller identification: the shortened protocol of the tests (fewer "
                        "averaged beats)")  # fmt: skip
    p.add_argument("--reference", choices=("paper", "circle", "figure_eight", "lawnmower"), default="paper",
                   help="reference trajectory")  # fmt: skip
    _add_robot_flags(p)
    p.add_argument("--duration", type=float, default=None,
                   help="session length (s; default 60, the protocol's length + 2 s for identification)")
    p.add_argument("--speed", type=float, default=1.0,
                   help="emulator only: session time runs this many times faster than the wall clock")
    p.add_argument("--fast", action="store_true", help="emulator only: simulated clock, as fast as possible")
    p.add_argument("--log-root", default=None, help="folder of session logs (default: data/sessions)")
    p.add_argument("--key-file", default=None, help=_KEY_HELP)
    p.set_defaults(func=_live)

    # their options live with their code (fishlab/identification/cli.py, fishlab/scaling/cli.py), parsed
    # there: importing those modules here would slow every other command by seconds
    p = sub.add_parser("identify", help="identify C_D, C_L, C_M, lambda from a session log into a robot file "
                       "(fishlab identify --help)", add_help=False)  # fmt: skip
    p.set_defaults(func=_identify, delegated=True)
    p = sub.add_parser("scaling", help="identify the scaling functions K_fx, K_fy, K_m into a scaling file "
                       "(fishlab scaling --help)", add_help=False)  # fmt: skip
    p.set_defaults(func=_scaling_command, delegated=True)
    return parser


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``fishlab`` console script."""
    from fishlab.config import ParameterError

    argv = sys.argv[1:] if argv is None else list(argv)
    parser = build_parser()
    args, rest = parser.parse_known_args(argv)
    if getattr(args, "delegated", False):
        args.rest = argv[argv.index(args.command) + 1:]  # parsed by the command's own parser
    elif rest:
        parser.error(f"unrecognized arguments: {' '.join(rest)}")
    try:
        code = args.func(args)
        sys.stdout.flush()
        return code
    except BrokenPipeError:
        # the reader went away (``fishlab table1 | head``): no traceback; send what is left to
        # /dev/null so the interpreter's own flush at exit does not fail again
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
        return 141  # as a process ended by SIGPIPE
    except (UsageError, ParameterError, ValueError, RuntimeError, OSError) as exc:
        message = " ".join(str(exc).split()) or type(exc).__name__
        print(f"fishlab {args.command}: error: {message}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"fishlab {args.command}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
