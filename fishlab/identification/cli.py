"""``python -m fishlab.identification``: the identification's command line (section IV-A).

``--session FOLDER [--robot my_robot.toml] [--out identified.toml]`` identifies ``C_D, C_L, C_M,
lambda`` from a recorded session log, prints both stages with their bootstrap intervals (a
"true" column only when the log carries true values, i.e. a simulated log) and, with ``--out``,
writes a NEW robot file: the ``--robot`` file's layout and known values with the four identified
values replaced and a provenance header. It never writes into the shipped ``data/``.
``--write-sample`` regenerates the committed sample log ``data/sample_session/`` (maintainers).

An application (like :mod:`fishlab.cli`): it may import every layer below it.
"""

from __future__ import annotations

import argparse
import shlex
import sys

from fishlab.identification.design import IdentificationDesign
from fishlab.identification.identify import identify_session, write_identified_robot
from fishlab.identification.sessions import write_sample
from fishlab.params import RobotParams
from fishlab.viz.tables import identification_markdown

__all__ = ["build_parser", "main"]


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of ``python -m fishlab.identification``."""
    parser = argparse.ArgumentParser(
        prog="python -m fishlab.identification",
        description="Identify C_D, C_L, C_M and lambda (section IV-A) from a session log and write them "
        "into a new robot file.",
    )
    parser.add_argument("--session", default=None,
                        help="identify from this session folder (log.csv, header.json)")  # fmt: skip
    parser.add_argument("--robot", default=None,
                        help="robot file with the known values (default: data/robot.toml)")  # fmt: skip
    parser.add_argument("--out", default=None, help="write the identified robot file here (a new file)")
    parser.add_argument("--overwrite", action="store_true", help="replace an existing --out file")
    parser.add_argument("--fast", action="store_true",
                        help="fewer bootstrap resamples (IdentificationDesign.shortened)")  # fmt: skip
    parser.add_argument("--write-sample", action="store_true",
                        help="regenerate data/sample_session/ (maintainers)")  # fmt: skip
    parser.add_argument("--folder", default=None,
                        help="--write-sample: output folder (default data/sample_session)")  # fmt: skip
    return parser


def main(argv=None) -> int:
    """Run the command line; returns the exit code (0 done, 1 a bad file or session, 2 nothing asked)."""
    argv = sys.argv[1:] if argv is None else list(argv)
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.write_sample:
        folder = write_sample(args.folder)
        print(f"wrote {folder}")
        return 0
    if not args.session:
        parser.print_help()
        return 2
    try:
        robot = RobotParams.paper() if args.robot is None else RobotParams.from_toml(args.robot)
        design = IdentificationDesign.default()
        result, header = identify_session(args.session, robot, design.shortened() if args.fast else design)
    except ValueError as exc:  # a bad file or a damaged/foreign session folder: one line, no traceback
        print(f"error: {exc}", file=sys.stderr)
        return 1
    truth = header.get("true_parameters")  # only a simulated log knows them
    print(f"session {args.session}: {len(result.rows)} experiments; known values from {robot.source}")
    print(identification_markdown(result, truth))
    if truth is None:
        print("(no true values in this log: a real robot's log has none)")
    if args.out:
        command = "python -m fishlab.identification " + shlex.join(argv)
        path = write_identified_robot(args.out, result, robot, args.session, header, command, args.overwrite)
        print(f"wrote {path} (stage-2 values; use it with --robot {path} or FISHLAB_ROBOT={path})")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
