"""The paper's full benchmark: shipped RL policy and MPC, nominal and failure, 4 x 64 runs;
and the robustness sweep (``atmo-bench sweep``) on a process pool against Ray.

Target: under 2 minutes on this 2-core machine. Timed as one run of ``atmo-bench disturbance``
(a subprocess, as a user would run it); the same run's per-part wall times come from its
``summary.json``.

The sweep is the issue's grid (T_m 0.1/0.15/0.2 s x nominal/paper_failure x latency 0/1/2
steps = 18 settings, 64 pushes each, shipped RL policy), run three times in the same call: a
pool of 2 processes, and a local Ray instance with 1 and with 2 CPUs. The sweep time excludes
starting Ray and drawing the pages (both reported apart); the three results.csv must be
identical.
"""

from __future__ import annotations

import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

POLICY = Path(__file__).resolve().parents[1] / "policies" / "atmo"


SWEEP_SETS = ("motor_time_constant=0.1,0.15,0.2", "efficiency=nominal,paper_failure",
              "latency_steps=0,1,2")
SWEEP_BACKENDS = (("pool, 2 processes", ("--workers", "2")),
                  ("Ray local, 1 worker", ("--ray", "local", "--workers", "1")),
                  ("Ray local, 2 workers", ("--ray", "local", "--workers", "2")))


def _sweep(out: Path, backend: tuple[str, ...]) -> tuple[float, dict]:
    started = time.perf_counter()
    subprocess.run([sys.executable, "-m", "atmo_deploy.bench.cli", "sweep", "--controller",
                    "rl", "--policy", str(POLICY),
                    *[a for s in SWEEP_SETS for a in ("--set", s)], "--grid", "8x8",
                    "--quiet", *backend, "-o", str(out)],
                   check=True, capture_output=True, text=True)
    wall = time.perf_counter() - started
    return wall, json.loads((out / "summary.json").read_text())["config"]


def sweep_scaling() -> list[dict]:
    """The robustness sweep's wall time on a pool of 2 processes and on 1 and 2 Ray workers,
    in one call (ratios against the pool)."""
    rows, results, measured = [], [], {}
    with tempfile.TemporaryDirectory() as tmp:
        for i, (name, backend) in enumerate(SWEEP_BACKENDS):
            out = Path(tmp) / f"sweep-{i}"
            command_s, config = _sweep(out, backend)
            measured[name] = config["wall_s"]
            results.append((out / "results.csv").read_bytes())
            rows.append({"area": "bench", "metric": f"sweep 18 settings x 64 pushes: {name}",
                         "value": config["wall_s"], "unit": "s",
                         "note": f"{config['wall_s'] / config['units']:.2f} s per setting; "
                                 f"Ray start {config['connect_s']:.1f} s; whole command "
                                 f"{command_s:.1f} s"})
    baseline = measured["pool, 2 processes"]
    for name, wall in measured.items():
        rows.append({"area": "bench", "metric": f"sweep time / pool of 2: {name}",
                     "value": wall / baseline, "unit": "x"})
    rows.append({"area": "bench", "metric": "sweep results.csv identical on the three backends",
                 "value": "yes" if len(set(results)) == 1 else "NO", "unit": ""})
    return rows


def run() -> list[dict]:
    """Wall time of the full benchmark and its headline results, and the sweep's scaling."""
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
        up_to = entry["recovered_up_to_cT"]
        every = "no push" if up_to is None else f"every push up to {up_to:g} c_T"
        speed = entry["touchdown_speed_mean"]
        touchdown = "no touchdown" if speed is None else f"touchdown {speed:.2f} m/s mean"
        rows.append({"area": "bench", "metric": f"{key}: success / recovered",
                     "value": f"{entry['success_rate']:.0%} / {entry['recovered_rate']:.0%}",
                     "unit": "", "note": f"{every} recovered, {touchdown}"})
    return rows + sweep_scaling()
