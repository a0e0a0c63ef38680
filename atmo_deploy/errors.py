"""User-facing errors and the CLI wrapper that turns them into one line and exit code 2."""

from __future__ import annotations

import sys
from collections.abc import Callable

EXIT_USAGE = 2


class AtmoError(Exception):
    """An error caused by the user's input (a file, a flag, a peer on the wire).

    The message must name the problem in one line; CLIs print it and exit with code 2.
    """


def run_cli(program: str, main: Callable[[list[str] | None], int | None],
            argv: list[str] | None = None) -> int:
    """Run a CLI entry point, mapping :class:`AtmoError` to a one-line message and exit 2.

    Args:
        program: name printed before the message (for example ``"atmo-sysid"``).
        main: the command's body; returns an exit code or None for success.
        argv: arguments without the program name; None means ``sys.argv[1:]``.

    Returns:
        The process exit code.
    """
    try:
        code = main(argv)
    except AtmoError as error:
        message = " ".join(str(error).split("\n"))
        print(f"{program}: error: {message}", file=sys.stderr)
        return EXIT_USAGE
    except KeyboardInterrupt:
        print(f"{program}: interrupted", file=sys.stderr)
        return 130
    return 0 if code is None else int(code)
