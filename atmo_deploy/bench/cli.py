"""`atmo-bench`: disturbance and actuator-failure benchmark (issue: bench)."""

from __future__ import annotations

import argparse
import sys

from atmo_deploy.errors import AtmoError, run_cli


def _main(argv: list[str] | None) -> int:
    parser = argparse.ArgumentParser(
        prog="atmo-bench", description="push and actuator-failure benchmark. Not implemented yet"
    )
    parser.parse_args(argv)
    raise AtmoError("not implemented yet in this version")


def main(argv: list[str] | None = None) -> int:
    """Entry point of `atmo-bench`."""
    return run_cli("atmo-bench", _main, argv)


if __name__ == "__main__":
    sys.exit(main())
