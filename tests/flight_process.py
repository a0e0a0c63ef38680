"""Running ``atmo-deploy fly`` as a process and acting on it once it is in offboard."""

from __future__ import annotations

import subprocess
from collections.abc import Callable


def fly_until_offboard(command: list[str], env: dict[str, str],
                       then: Callable[[subprocess.Popen], None],
                       timeout_s: float = 120.0) -> tuple[int, str]:
    """Run ``command`` (an ``atmo-deploy fly``); when it prints its offboard phase, call
    ``then`` with the process (send it a signal, stall it). Returns its exit code and everything
    it printed; the process never outlives the call."""
    process = subprocess.Popen(command, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                               text=True, env=env)
    lines = []
    try:
        for line in process.stdout:
            lines.append(line)
            if "offboard:" in line:
                then(process)
                break
        rest, _ = process.communicate(timeout=timeout_s)
    finally:
        if process.poll() is None:
            process.kill()
            process.wait()
    return process.returncode, "".join(lines) + rest
