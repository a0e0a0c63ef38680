"""`atmo-train`: domain-randomised PPO training (issue: train)."""

from __future__ import annotations

import argparse
import sys

from atmo_deploy.errors import AtmoError, run_cli


def _main(argv: list[str] | None) -> int:
    parser = argparse.ArgumentParser(
        prog="atmo-train", description="domain-randomised PPO training. Not implemented yet"
    )
    parser.parse_args(argv)
    raise AtmoError("not implemented yet in this version")


def main(argv: list[str] | None = None) -> int:
    """Entry point of `atmo-train`."""
    return run_cli("atmo-train", _main, argv)


if __name__ == "__main__":
    sys.exit(main())
