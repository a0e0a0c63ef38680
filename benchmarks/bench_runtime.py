"""Runtime figures: policy inference (onnxruntime vs TorchScript), control-loop tick latency
and the loopback floor (a bare UDP echo between two processes, measured in the same run).

Targets (issue fly): inference p50 <= 50 us with onnxruntime, tick p99 <= 1 ms. The tick is
"state received -> command sent" (observation, inference, the link's send). Interleaved
flights per link (MAVLink, uXRCE-DDS) in the same run, with the DDS tick p99 against the
MAVLink one over the pooled ticks (issue 12: no worse), and the DDS publish -> receive
latency on loopback. The machine is shared; figures are medians / p99 of this run.
"""

from __future__ import annotations

import json
import os
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

os.environ.setdefault("MAVLINK20", "1")

REPO = Path(__file__).resolve().parents[1]
POLICY_DIR = REPO / "policies" / "atmo"
AREA = "runtime"

_ECHO = """
import socket, sys
sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
sock.bind(("127.0.0.1", 0))
print(sock.getsockname()[1], flush=True)
while True:
    data, peer = sock.recvfrom(2048)
    if data == b"quit":
        break
    sock.sendto(data, peer)
"""


def _bundle() -> tuple[Path, str]:
    if (POLICY_DIR / "policy.json").is_file():
        return POLICY_DIR, "shipped policy"
    import torch

    from atmo_deploy import contract
    from atmo_deploy.train.export import bundle_metadata, export_bundle

    class Net(torch.nn.Module):
        def __init__(self) -> None:
            super().__init__()
            layers: list[torch.nn.Module] = [torch.nn.Linear(contract.OBS_SIZE, 128),
                                             torch.nn.ELU()]
            for _ in range(2):
                layers += [torch.nn.Linear(128, 128), torch.nn.ELU()]
            self.mlp = torch.nn.Sequential(*layers, torch.nn.Linear(128, contract.ACTION_SIZE))

        def forward(self, obs: torch.Tensor) -> torch.Tensor:
            return self.mlp(obs)

    directory = Path(tempfile.mkdtemp(prefix="atmo-bench-policy-"))
    export_bundle(Net(), directory, bundle_metadata(control_period=0.02, tilt_rate_min=-1.0))
    return directory, "untrained ATMO-size network (no shipped policy)"


def _percentiles(samples: list[float] | np.ndarray) -> tuple[float, float]:
    return float(np.percentile(samples, 50)), float(np.percentile(samples, 99))


def _inference_rows(directory: Path, note: str) -> list[dict]:
    from atmo_deploy.policy import load_policy

    rows = []
    obs = np.zeros((1, 69), dtype=np.float32)
    for backend, label in (("onnx", "onnxruntime"), ("torchscript", "torchscript")):
        policy = load_policy(directory, backend=backend)
        if backend == "torchscript":
            import torch

            torch.set_num_threads(1)  # as atmo-deploy runs it; 2 threads contend at batch 1
        for _ in range(300):
            policy(obs)
        samples = []
        for _ in range(3000):
            started = time.perf_counter()
            policy(obs)
            samples.append((time.perf_counter() - started) * 1e6)
        p50, p99 = _percentiles(samples)
        target = "<= 50" if label == "onnxruntime" else ""
        threads = "1 intra-op thread"
        rows.append({"area": AREA, "metric": f"inference p50 ({label})", "value": p50,
                     "unit": "us", "target": target,
                     "note": f"p99 {p99:.1f} us; {threads}; {note}"})
    return rows


def _isolated_tick_rows(directory: Path) -> list[dict]:
    """ControlLoop.tick with each real link sending on loopback (no emulator): MAVLink to a
    local UDP socket, DDS to its topics (no reader)."""
    from atmo_deploy.control import VehicleState
    from atmo_deploy.policy import RLController
    from atmo_deploy.px4.dds import loopback_config
    from atmo_deploy.runtime.links.dds import DdsLink
    from atmo_deploy.runtime.links.mavlink import MavlinkLink
    from atmo_deploy.runtime.links.options import free_dds_domain
    from atmo_deploy.runtime.loop import ControlLoop
    from atmo_deploy.runtime.telemetry import VehicleClock
    from atmo_deploy.runtime.tilt.vehicle import VehicleTilt

    sink = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sink.bind(("127.0.0.1", 0))
    links = {"mavlink": lambda: MavlinkLink(f"udpout://127.0.0.1:{sink.getsockname()[1]}"),
             "dds": lambda: DdsLink(domain=free_dds_domain(), px4="1.18",
                                    config=loopback_config(), discover_timeout_s=0.1,
                                    say=lambda _: None)}
    state = VehicleState(time_s=1.0, position_enu=np.array([0.1, 0.0, 1.2]),
                         quat_enu_flu=np.array([1.0, 0.0, 0.0, 0.0]), velocity_enu=np.zeros(3),
                         rates_flu=np.zeros(3), tilt_rad=0.0)
    rows = []
    for name, open_link in links.items():
        link = open_link()
        loop = ControlLoop(RLController(directory / "policy.onnx"), link, VehicleTilt(link),
                           VehicleClock(), None)
        for _ in range(3300):
            loop.tick(state, time.perf_counter())
        link.close()
        p50, p99 = _percentiles(loop.stats.tick_ms[300:])
        rows += [{"area": AREA, "metric": f"tick p50 (loop alone, {name})", "value": p50,
                  "unit": "ms", "note": f"p99 {p99:.3f} ms; observation + onnxruntime + "
                  f"{'MAVLink pack/send' if name == 'mavlink' else 'four DDS samples'}"},
                 {"area": AREA, "metric": f"tick p99 (loop alone, {name})", "value": p99,
                  "unit": "ms", "target": "<= 1"}]
    sink.close()
    return rows


FLIGHT_PAIRS = int(os.environ.get("ATMO_BENCH_FLIGHT_PAIRS", "4"))
"""Flights per link (MAVLink and DDS alternate, the first link of each pair alternating too):
a p99 over one 150-tick flight is close to its worst tick, so the ticks of every landed
flight of a link are pooled."""


def _fly(directory: Path, link: str) -> tuple[dict, np.ndarray] | None:
    """One ``fly --sim`` flight: its report and the tick times of its log (ms)."""
    from atmo_deploy.flightlog import TOPICS, read_flight_log
    from atmo_deploy.px4.dds import loopback_environment

    with tempfile.TemporaryDirectory(prefix="atmo-bench-fly-") as tmp:
        report_path, log_path = Path(tmp) / "report.json", Path(tmp) / "f.mcap"
        subprocess.run([sys.executable, "-m", "atmo_deploy.runtime.cli", "fly", "--sim",
                        "--link", link, "--speed", "1", "--policy",
                        str(directory / "policy.onnx"), "--log", str(log_path),
                        "--report", str(report_path)],
                       capture_output=True, timeout=240, check=False,
                       env=loopback_environment())
        if not report_path.is_file():
            return None
        ticks = read_flight_log(log_path).arrays(TOPICS.loop_timing, "tick_ms")
        return json.loads(report_path.read_text()), np.asarray(ticks, dtype=float)


def _flight_rows(directory: Path, note: str) -> list[dict]:
    """``FLIGHT_PAIRS`` flights per link against the emulator, interleaved in this run: the
    same policy, the same loop; ticks pooled over the flights that landed."""
    order = [("mavlink", "dds") if k % 2 == 0 else ("dds", "mavlink")
             for k in range(FLIGHT_PAIRS)]
    flights: dict[str, list[dict]] = {"mavlink": [], "dds": []}
    ticks: dict[str, list[np.ndarray]] = {"mavlink": [], "dds": []}
    for pair in order:
        for link in pair:
            flown = _fly(directory, link)
            if flown is None:
                flights[link].append({})
                continue
            report, tick_ms = flown
            flights[link].append(report)
            if report.get("success"):  # a flight cut short by a failsafe is not comparable
                ticks[link].append(tick_ms)
    rows: list[dict] = []
    p99: dict[str, float] = {}
    for link, reports in flights.items():
        landed = [r for r in reports if r.get("success")]
        rows.append({"area": AREA, "metric": f"flights landed ({link})",
                     "value": f"{len(landed)}/{len(reports)}", "unit": "",
                     "note": "; ".join(_landing(r) for r in reports)})
        if not ticks[link]:
            continue
        pooled = np.concatenate(ticks[link])
        p50, p99[link] = _percentiles(pooled)
        flown = (f"{len(pooled)} ticks of {len(landed)} flights vs atmo-hil serve --speed 1; "
                 f"{note}")
        rows += [{"area": AREA, "metric": f"tick p50 (in flight, {link})", "value": p50,
                  "unit": "ms", "note": flown},
                 {"area": AREA, "metric": f"tick p99 (in flight, {link})", "value": p99[link],
                  "unit": "ms", "target": "<= 1",
                  "note": "emulator and runtime share the 2 cores; per flight "
                  + ", ".join(f"{r['tick_ms_p99']:.2f}" for r in landed)},
                 {"area": AREA, "metric": f"inference p50 (in flight, {link})",
                  "value": float(np.median([r["inference_us_p50"] for r in landed])),
                  "unit": "us", "target": "<= 50", "note": "median of the flights' p50"},
                 {"area": AREA, "metric": f"state age p50 (in flight, {link})",
                  "value": float(np.median([r["state_age_ms_p50"] for r in landed])),
                  "unit": "ms", "note": "estimate stamp -> command sent, vehicle time; "
                  "median of the flights' p50"}]
    if len(p99) == 2 and p99["mavlink"]:
        rows.append({"area": AREA, "metric": "tick p99 ratio dds / mavlink",
                     "value": p99["dds"] / p99["mavlink"], "unit": "x", "target": "<= 1",
                     "note": "pooled ticks of the landed flights, interleaved in this run"})
    return rows


def _landing(report: dict) -> str:
    if not report:
        return "no report"
    if report.get("touchdown_tilt_deg") is None:
        return f"failsafe: {report.get('failsafe')}"
    return (f"{report['touchdown_tilt_deg']:.1f} deg {report['touchdown_speed']:.2f} m/s "
            f"{report['distance_to_goal']:.2f} m")


_DDS_ECHO = """
import sys, time
from atmo_deploy.px4.dds import DdsNode, loopback_config, qos_set
from atmo_deploy.px4.topics import Px4Topic
node = DdsNode(int(sys.argv[1]), loopback_config())
qos = qos_set()
ping = node.reader(Px4Topic("bench/ping", "ActuatorMotors"), "1.18", None, qos.px4_in_reader)
pong = node.writer(Px4Topic("bench/pong", "ActuatorMotors"), "1.18", None, qos.px4_in_writer)
print("ready", flush=True)
deadline = time.monotonic() + 60.0
while time.monotonic() < deadline:
    for sample, raw in ping.take():
        if sample.timestamp == 0:
            sys.exit(0)
        pong.write_raw(raw)
    time.sleep(0.00005)
"""


def _dds_rows() -> list[dict]:
    """ActuatorMotors round trips between two processes over Cyclone DDS on loopback."""
    from atmo_deploy.px4.dds import DdsNode, loopback_config, loopback_environment, qos_set
    from atmo_deploy.px4.topics import Px4Topic
    from atmo_deploy.runtime.links.options import free_dds_domain

    domain = free_dds_domain()
    echo = subprocess.Popen([sys.executable, "-c", _DDS_ECHO, str(domain)],
                            stdout=subprocess.PIPE, text=True, env=loopback_environment())
    node = DdsNode(domain, loopback_config())
    try:
        echo.stdout.readline()
        qos = qos_set()
        ping = node.writer(Px4Topic("bench/ping", "ActuatorMotors"), "1.18", None,
                           qos.px4_in_writer)
        pong = node.reader(Px4Topic("bench/pong", "ActuatorMotors"), "1.18", None,
                           qos.px4_in_reader)
        sample = ping.data_type(timestamp=1, timestamp_sample=0, reversible_flags=0,
                                control=[0.5] * 4 + [float("nan")] * 8)
        samples = []
        deadline = time.monotonic() + 5.0
        while not pong.take() and time.monotonic() < deadline:  # until both sides matched
            ping.write(sample)
            time.sleep(0.01)
        for k in range(1200):
            sample.timestamp = k + 2
            started = time.perf_counter()
            ping.write(sample)
            while not pong.take():
                if time.perf_counter() - started > 0.5:
                    break
            if k >= 200:
                samples.append((time.perf_counter() - started) * 1e6)
        sample.timestamp = 0
        ping.write(sample)
    finally:
        node.close()
        echo.wait(timeout=10)
    p50, p99 = _percentiles(samples)
    return [{"area": AREA, "metric": "DDS publish -> receive p50 (loopback)", "value": p50 / 2,
             "unit": "us", "note": f"half the ActuatorMotors round trip between two processes "
             f"(RTT p50 {p50:.0f} us, p99 {p99:.0f} us); Cyclone DDS, loopback configuration"}]


def _loopback_rows() -> list[dict]:
    echo = subprocess.Popen([sys.executable, "-c", _ECHO], stdout=subprocess.PIPE, text=True)
    try:
        port = int(echo.stdout.readline())
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        sock.settimeout(1.0)
        payload = bytes(55)  # a packed SET_ACTUATOR_CONTROL_TARGET
        samples = []
        for k in range(2200):
            started = time.perf_counter()
            sock.sendto(payload, ("127.0.0.1", port))
            sock.recvfrom(2048)
            if k >= 200:
                samples.append((time.perf_counter() - started) * 1e6)
        sock.sendto(b"quit", ("127.0.0.1", port))
        sock.close()
    finally:
        echo.wait(timeout=5)
    p50, p99 = _percentiles(samples)
    return [{"area": AREA, "metric": "loopback UDP echo RTT p50", "value": p50, "unit": "us",
             "note": f"p99 {p99:.1f} us; two processes, 55-byte datagram: the floor"}]


def run() -> list[dict]:
    """All runtime rows."""
    directory, note = _bundle()
    rows = _inference_rows(directory, note)
    rows += _isolated_tick_rows(directory)
    rows += _loopback_rows()
    rows += _dds_rows()
    rows += _flight_rows(directory, note)
    return rows


if __name__ == "__main__":
    for row in run():
        print(row)
