"""Files written whole or not at all: a reader (or a resume after a kill) sees the old
contents or the new ones, never a half-written file."""

from __future__ import annotations

import json
import os
from collections.abc import Callable
from pathlib import Path
from typing import Any

PARTIAL_SUFFIX = ".partial"


def replace_atomically(path: Path, write: Callable[[Path], None]) -> None:
    """Call ``write`` on ``path`` + ``.partial`` in the same folder, then rename it to
    ``path`` (a rename within a folder is atomic on POSIX). If ``write`` fails, ``path`` is
    left as it was and the partial file is removed."""
    partial = path.with_name(path.name + PARTIAL_SUFFIX)
    try:
        write(partial)
        os.replace(partial, path)
    finally:
        partial.unlink(missing_ok=True)


def write_json_atomically(path: Path, data: Any) -> None:
    """Write ``data`` to ``path`` as indented JSON, atomically."""
    replace_atomically(path, lambda partial: partial.write_text(json.dumps(data, indent=2) + "\n"))
