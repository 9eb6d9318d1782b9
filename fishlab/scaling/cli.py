"""``fishlab scaling`` (also ``python -m fishlab.scaling``): identify the scaling functions against
the plant, write or check a file."""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from fishlab.params import ParameterError, RobotParams
from fishlab.scaling.fit import identify_scaling
from fishlab.scaling.steady import default_grid
from fishlab.scaling.store import (
    VARIANTS,
    is_shipped_data,
    load_scaling,
    variant_robot,
    variant_scaling_file,
    write_scaling,
)

__all__ = ["DESCRIPTION", "add_arguments", "build_parser", "run", "main"]

#: What the command does (``fishlab scaling --help``).
DESCRIPTION = ("Identify the scaling functions K_fx, K_fy, K_m of the averaged model (10) against the "
               "plant and write them into a scaling file (--write), or compare a fresh identification "
               "with a file (--check). Your own robot: --write --robot my_robot.toml --out my_scaling.toml "
               "(768 plant runs; progress on stderr).")  # fmt: skip


def main(argv=None) -> int:
    """``python -m fishlab.scaling (--write | --check) [--variant NAME] [--robot FILE --out FILE] [--quick]``.

    ``--write`` alone re-identifies the shipped ``data/scaling.toml`` (with ``--variant``,
    ``data/scaling_<variant>.toml``). ``--robot FILE`` identifies the scaling of your own robot
    (a file laid out like ``data/robot.toml``) and needs ``--out FILE``; ``--out`` alone writes
    Table I's identification elsewhere. ``--out`` never points into the data folder, so the
    shipped files change only with ``--write`` and neither option. ``--quick`` uses the coarse
    grids (for tests; only with ``--out``). ``--check`` compares a fresh identification with the
    file (``--out`` or the shipped one). The same command as ``fishlab scaling``.
    """
    parser = build_parser()
    return run(parser.parse_args(argv), parser)


def build_parser(prog: str = "python -m fishlab.scaling") -> argparse.ArgumentParser:
    """The argument parser of ``python -m fishlab.scaling`` (``fishlab scaling``)."""
    parser = argparse.ArgumentParser(prog=prog, description=DESCRIPTION)
    add_arguments(parser)
    return parser


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The options of ``fishlab scaling`` / ``python -m fishlab.scaling``."""
    group = parser.add_mutually_exclusive_group(required=True)
    group.add_argument("--write", action="store_true", help="identify and write the file")
    group.add_argument("--check", action="store_true", help="compare a fresh identification with the file")
    parser.add_argument(
        "--variant", choices=sorted(VARIANTS), default=None,
        help="robot variant beyond the paper (own file data/scaling_<variant>.toml)",
    )  # fmt: skip
    parser.add_argument("--robot", type=Path, default=None, help="your robot's file (as data/robot.toml)")
    parser.add_argument("--out", type=Path, default=None, help="file to write or check (outside data/)")
    parser.add_argument("--quick", action="store_true", help="coarse grids (72 + 36 runs; only with --out)")


def run(args: argparse.Namespace, parser: argparse.ArgumentParser) -> int:
    """Carry out parsed options (errors through ``parser.error``, exit code 2)."""
    if args.robot is not None and args.out is None:
        parser.error("--robot needs --out: the shipped data/scaling*.toml come from data/robot.toml only")
    if args.quick and args.out is None:
        parser.error("--quick needs --out: the shipped files come from the full grid")
    if args.out is not None and is_shipped_data(args.out):
        parser.error(f"--out {args.out} lies in the shipped data folder; choose a path outside it")
    try:
        base = RobotParams.paper() if args.robot is None else RobotParams.from_toml(args.robot)
    except ParameterError as err:
        parser.error(str(err))
    if args.write:
        command = f"{parser.prog} --write"
        if args.variant is not None:
            command += f" --variant {args.variant}"
        if args.robot is not None:
            command += f" --robot {args.robot}"
        if args.out is not None:
            command += f" --out {args.out}"
        if args.quick:
            command += " --quick"
        text = write_scaling(args.out, base, variant=args.variant, quick=args.quick,
                             command=None if args.out is None else command, progress=True)  # fmt: skip
        print(text)
        if args.out is not None:
            print(f"wrote {args.out} (identified for {base.source}; use it with --scaling {args.out} or "
                  f"FISHLAB_SCALING={args.out})")  # fmt: skip
        return 0
    robot = base if args.variant is None else variant_robot(args.variant, base)
    fit, _ = identify_scaling(robot, default_grid(robot, coarse=args.quick), progress=True)
    committed = load_scaling(variant_scaling_file(args.variant) if args.out is None else args.out)
    fresh = np.array(fit.coefficients)
    stored = np.array(committed.coefficients)
    diff = float(np.max(np.abs(fresh - stored)))
    print(f"max |coefficient difference| = {diff:.3g}")
    return 0 if diff < 1e-9 else 1


if __name__ == "__main__":
    raise SystemExit(main())
