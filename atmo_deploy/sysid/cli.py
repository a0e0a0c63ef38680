"""`atmo-sysid`: identify c_T, c_M, T_m and latency (issue: sysid)."""

from __future__ import annotations

import argparse
import sys

from atmo_deploy.errors import AtmoError, run_cli


def _main(argv: list[str] | None) -> int:
    parser = argparse.ArgumentParser(
        prog="atmo-sysid", description="identify c_T, c_M, T_m and latency. Not implemented yet"
    )
    parser.parse_args(argv)
    raise AtmoError("not implemented yet in this version")


def main(argv: list[str] | None = None) -> int:
    """Entry point of `atmo-sysid`."""
    return run_cli("atmo-sysid", _main, argv)


if __name__ == "__main__":
    sys.exit(main())
