"""The ``fishlab`` command line: ``fishlab reproduce``, ``fishlab table1``, ``fishlab simulate``."""

from __future__ import annotations

import argparse
import math
import sys
import time

__all__ = ["build_parser", "main"]


def _reproduce(args) -> int:
    from fishlab.reproduce import reproduce

    start = time.perf_counter()
    summary = reproduce(args.results, only=args.only)
    print(summary.read_text())
    print(f"wrote {summary.parent} in {time.perf_counter() - start:.1f} s")
    return 0


def _table1(args) -> int:
    from fishlab.params import RobotParams
    from fishlab.reproduce import table1_markdown

    robot = RobotParams.from_toml(args.robot) if args.robot else RobotParams.paper()
    print(table1_markdown(robot))
    return 0


def _simulate(args) -> int:
    """Open-loop plant run for fixed fin beats; prints the final state and the run time."""
    from fishlab.model import BeatPair, simulate_plant
    from fishlab.params import RobotParams

    robot = RobotParams.from_toml(args.robot) if args.robot else RobotParams.paper()
    right = robot.beat(math.radians(args.amp_right_deg), args.zeta)
    left = robot.beat(math.radians(args.amp_left_deg), args.zeta)
    for beat, name in ((right, "--amp-right-deg"), (left, "--amp-left-deg")):
        robot.check_beat(beat, name)
    beats = [BeatPair(right, left)] * math.ceil(args.duration / robot.period)
    start = time.perf_counter()
    traj = simulate_plant(robot, beats, [0.0, 0.0, 0.0, 0.0, 0.0, 0.0])
    elapsed = time.perf_counter() - start
    X, Y, psi, vx, vy, wz = traj.final
    print(f"t = {traj.t[-1]:.1f} s: X = {X:.4f} m, Y = {Y:.4f} m, psi = {math.degrees(psi):.2f} deg, "
          f"v = ({vx:.4f}, {vy:.4f}) m/s, omega = {wz:.4f} rad/s")  # fmt: skip
    print(f"simulated {traj.t[-1]:.0f} s in {elapsed:.3f} s ({traj.t[-1] / elapsed:.0f}x real time)")
    return 0


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of the ``fishlab`` command."""
    parser = argparse.ArgumentParser(prog="fishlab", description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True)

    p = sub.add_parser("reproduce", help="execute every notebook into results/ (figures, summary.md)")
    p.add_argument("--results", default=None, help="output folder (default: <repository>/results)")
    p.add_argument("--only", nargs="*", default=None, help="run only notebooks whose names contain these")
    p.set_defaults(func=_reproduce)

    p = sub.add_parser("table1", help="print Table I and the derived constants")
    p.add_argument("--robot", default=None, help="robot TOML file (default: data/robot.toml)")
    p.set_defaults(func=_table1)

    p = sub.add_parser("simulate", help="open-loop plant run with fixed fin beats")
    p.add_argument("--robot", default=None, help="robot TOML file (default: data/robot.toml)")
    p.add_argument("--amp-right-deg", type=float, default=30.0, help="right amplitude (deg)")
    p.add_argument("--amp-left-deg", type=float, default=30.0, help="left amplitude (deg)")
    p.add_argument("--zeta", type=float, default=3.0, help="power-to-recovery ratio (both fins)")
    p.add_argument("--duration", type=float, default=60.0, help="seconds")
    p.set_defaults(func=_simulate)
    return parser


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``fishlab`` console script."""
    args = build_parser().parse_args(argv)
    try:
        return args.func(args)
    except (ValueError, RuntimeError) as exc:
        print(f"fishlab {args.command}: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
