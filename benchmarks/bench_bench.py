"""The paper's full benchmark: shipped RL policy and MPC, nominal and failure, 4 x 64 runs.

Target: under 2 minutes on this 2-core machine. Timed as one run of ``atmo-bench disturbance``
(a subprocess, as a user would run it); the same run's per-part wall times come from its
``summary.json``.
"""

from __future__ import annotations

import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

POLICY = Path(__file__).resolve().parents[1] / "policies" / "atmo"


def run() -> list[dict]:
    """Wall time of the full benchmark and its headline results."""
    if not (POLICY / "policy.json").exists():
        return [{"area": "bench", "metric": "full benchmark", "value": "skipped", "unit": "",
                 "note": "no shipped policy in policies/atmo"}]
    with tempfile.TemporaryDirectory() as tmp:
        started = time.perf_counter()
        subprocess.run([sys.executable, "-m", "atmo_deploy.bench.cli", "disturbance",
                        "--controller", "rl", "--policy", str(POLICY), "--controller", "mpc",
                        "--all-conditions", "--grid", "8x8", "--quiet", "-o", tmp],
                       check=True, capture_output=True, text=True)
        wall = time.perf_counter() - started
        summary = json.loads((Path(tmp) / "summary.json").read_text())
    rows = [{"area": "bench", "metric": "full benchmark (RL + MPC, nominal + failure, 256 runs)",
             "value": wall, "unit": "s", "target": "< 120",
             "note": ", ".join(f"{k} {v:.1f} s" for k, v in summary["config"]["wall_s"].items())}]
    for key, entry in summary["results"].items():
        rows.append({"area": "bench", "metric": f"{key}: success / recovered",
                     "value": f"{entry['success_rate']:.0%} / {entry['recovered_rate']:.0%}",
                     "unit": "", "note": f"recovered up to {entry['recovered_up_to_cT']} c_T, "
                                         f"touchdown {entry['touchdown_speed_mean']} m/s mean"})
    return rows
