"""`atmo-deploy`: fly a policy over MAVLink (issue: fly)."""

from __future__ import annotations

import argparse
import sys

from atmo_deploy.errors import AtmoError, run_cli


def _main(argv: list[str] | None) -> int:
    parser = argparse.ArgumentParser(
        prog="atmo-deploy", description="fly a policy over MAVLink. Not implemented yet"
    )
    parser.parse_args(argv)
    raise AtmoError("not implemented yet in this version")


def main(argv: list[str] | None = None) -> int:
    """Entry point of `atmo-deploy`."""
    return run_cli("atmo-deploy", _main, argv)


if __name__ == "__main__":
    sys.exit(main())
