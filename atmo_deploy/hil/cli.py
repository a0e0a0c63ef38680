"""`atmo-hil`: the MuJoCo hardware-in-the-loop emulator and model tools."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from atmo_deploy.errors import AtmoError, run_cli
from atmo_deploy.vehicle import build_mjcf, load_vehicle


def _cmd_mjcf(args: argparse.Namespace) -> int:
    vehicle = load_vehicle(args.vehicle)
    text = build_mjcf(vehicle, spawn_height=args.spawn_height)
    if args.output == "-":
        sys.stdout.write(text)
        return 0
    path = Path(args.output)
    try:
        tmp = path.with_name(path.name + ".tmp")
        tmp.write_text(text)
        tmp.replace(path)
    except OSError as error:
        raise AtmoError(f"cannot write {path}: {error.strerror}") from error
    print(f"wrote {path} (vehicle {vehicle.name!r}, {vehicle.total_mass:.3f} kg)")
    return 0


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of ``atmo-hil``."""
    parser = argparse.ArgumentParser(prog="atmo-hil", description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True)
    mjcf = sub.add_parser("mjcf", help="write the MuJoCo model (MJCF) generated from a vehicle")
    mjcf.add_argument("--vehicle", help="vehicle.yaml (default: the ATMO defaults)")
    mjcf.add_argument("-o", "--output", default="atmo.xml", help="output file, - for stdout")
    mjcf.add_argument("--spawn-height", type=float, default=1.0,
                      help="initial height of the base above the ground (m)")
    mjcf.set_defaults(handler=_cmd_mjcf)
    return parser


def _main(argv: list[str] | None) -> int:
    args = build_parser().parse_args(argv)
    return args.handler(args)


def main(argv: list[str] | None = None) -> int:
    """Entry point of ``atmo-hil``."""
    return run_cli("atmo-hil", _main, argv)


if __name__ == "__main__":
    sys.exit(main())
