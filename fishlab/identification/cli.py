"""``fishlab identify`` (also ``python -m fishlab.identification``): the identification's command
line (section IV-A).

``--session FOLDER [--robot my_robot.toml] [--out identified.toml]`` identifies ``C_D, C_L, C_M,
lambda`` from a recorded session log, prints both stages with their bootstrap intervals (a
"true" column when the true values are known: a simulated log carries them, and a log the
emulator recorded names the robot it emulated in its header) and, with ``--out``,
writes a NEW robot file: the ``--robot`` file's layout and known values with the four identified
values replaced and a provenance header. It never writes into the shipped ``data/``.
``--write-sample`` regenerates the committed sample log ``data/sample_session/`` (maintainers).

An application (like :mod:`fishlab.cli`): it may import every layer below it.
"""

from __future__ import annotations

import argparse
import shlex
import sys
import time

from fishlab.identification.design import IdentificationDesign
from fishlab.identification.identify import PARAMETERS, identify_session, write_identified_robot
from fishlab.identification.sessions import write_sample
from fishlab.scaling import choose_robot
from fishlab.viz.tables import identification_markdown

__all__ = ["DESCRIPTION", "add_arguments", "build_parser", "run", "main"]

#: What the command does (``fishlab identify --help``).
DESCRIPTION = ("Identify C_D, C_L, C_M and lambda (section IV-A) from a session log and write them into a "
               "new robot file.")  # fmt: skip


def build_parser(prog: str = "python -m fishlab.identification") -> argparse.ArgumentParser:
    """The argument parser of ``python -m fishlab.identification`` (``fishlab identify``)."""
    parser = argparse.ArgumentParser(prog=prog, description=DESCRIPTION)
    add_arguments(parser)
    return parser


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The options of ``fishlab identify`` / ``python -m fishlab.identification``."""
    parser.add_argument("--session", default=None,
                        help="identify from this session folder (log.csv, header.json)")  # fmt: skip
    parser.add_argument("--robot", default=None,
                        help="robot file with the known values (default: $FISHLAB_ROBOT, else "
                             "data/robot.toml)")  # fmt: skip
    parser.add_argument("--out", default=None, help="write the identified robot file here (a new file)")
    parser.add_argument("--overwrite", action="store_true", help="replace an existing --out file")
    parser.add_argument("--fast", action="store_true",
                        help="fewer bootstrap resamples (IdentificationDesign.shortened)")  # fmt: skip
    parser.add_argument("--write-sample", action="store_true",
                        help="regenerate data/sample_session/ (maintainers)")  # fmt: skip
    parser.add_argument("--folder", default=None,
                        help="--write-sample: output folder (default data/sample_session)")  # fmt: skip


def main(argv=None) -> int:
    """Run the command line; returns the exit code (0 done, 1 a bad file or session, 2 nothing asked)."""
    argv = sys.argv[1:] if argv is None else list(argv)
    parser = build_parser()
    return run(parser.parse_args(argv), parser, argv)


def _truth(header: dict):
    """``(true values or None, what they are)`` of a session log: a simulated log's
    ``true_parameters``; for a log the emulator recorded, the values of the robot it emulated
    (the header's ``robot``: the emulator runs the plant with exactly them)."""
    truth = header.get("true_parameters")
    if truth is not None:
        return truth, None
    robot = header.get("robot") or {}
    if header.get("mode") == "emulator" and all(isinstance(robot.get(k), int | float) for k in PARAMETERS):
        return ({k: float(robot[k]) for k in PARAMETERS},
                f'(true column: the emulated robot\'s values, from {robot.get("source", "the log header")})')
    if header.get("mode") == "hardware":
        return None, "(no true column: a real robot's log has no true values)"
    return None, "(no true column: this log carries no true values)"


def run(args: argparse.Namespace, parser: argparse.ArgumentParser, argv=()) -> int:
    """Carry out parsed options; returns the exit code."""
    if args.write_sample:
        folder = write_sample(args.folder)
        print(f"wrote {folder}")
        return 0
    if not args.session:
        parser.print_help()
        return 2
    try:
        robot = choose_robot(args.robot).robot  # --robot, else FISHLAB_ROBOT, else Table I
        design = IdentificationDesign.default()
        design = design.shortened() if args.fast else design
        print(f"identifying C_D, C_L, C_M, lambda from {args.session} (known values from {robot.source}): "
              f"stage 1 least squares, stage 2 output error, {design.bootstrap} bootstrap resamples each ...",
              file=sys.stderr, flush=True)  # fmt: skip
        start = time.perf_counter()
        result, header = identify_session(args.session, robot, design)
    except ValueError as exc:  # a bad file or a damaged/foreign session folder: one line, no traceback
        print(f"error: {exc}", file=sys.stderr)
        return 1
    print(f"... done in {time.perf_counter() - start:.1f} s", file=sys.stderr, flush=True)
    truth, note = _truth(header)
    print(f"session {args.session}: {len(result.rows)} experiments; known values from {robot.source}")
    print(identification_markdown(result, truth))
    if note:
        print(note)
    if args.out:
        command = f"{parser.prog} " + shlex.join(argv)
        path = write_identified_robot(args.out, result, robot, args.session, header, command, args.overwrite)
        print(f"wrote {path} (stage-2 values; use it with --robot {path} or FISHLAB_ROBOT={path})")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
