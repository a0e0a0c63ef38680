"""Floods against a real ``atmo-hil serve`` at real time (loopback only, 2 s each, 10 000
datagrams/s from ``python -m atmo_deploy.hil.flood``): random bytes, oversized datagrams (the
report's finding: 200 of them stopped ODOMETRY), valid frames from 256 source addresses, and
HEARTBEATs from them. HEARTBEAT stays at 1 Hz, ODOMETRY at >= 95 Hz of wall time, and no
address that sent no HEARTBEAT receives a stream.

Rates are measured on the emulator's own clocks, so that a slow test client (reading a backlog)
cannot inflate or deflate them: SYSTEM_TIME (raised to 10 Hz) pairs the emulator's wall clock
with vehicle time, ODOMETRY stamps count the 100 Hz stream, and each HEARTBEAT takes the
vehicle time of the ODOMETRY that arrived just before it (one socket, in order). A quiet second
just before each flood is the baseline: on a machine so loaded that even the quiet emulator
falls behind real time (shared CI cores), the flood may cost at most 5 % of the quiet rate. A
flood that misses the rate is measured once more (a neighbour's job on the shared cores can
stall any real-time process for a second); both must miss for the test to fail."""

import itertools
import json
import os
import subprocess
import sys
import time
from dataclasses import dataclass

import pytest
from hil_harness import STREAM_TYPES, Client, running_emulator

from atmo_deploy.hil.flood import FLOOD_KINDS

FLOOD_S = 2.0
QUIET_S = 1.0
RATE_HZ = 10_000

# The flood's rate and the emulator's pace are wall-clock figures: these tests run in the
# realtime tests' group, one after another with the flights, never beside one (tests/conftest.py).
pytestmark = pytest.mark.realtime


@pytest.fixture(scope="module")
def vehicle():
    with running_emulator(speed=1.0) as hil:
        client = Client(hil.port)  # with a 4 MB receive buffer: it may lag, never drop
        try:
            client.wait_for("HEARTBEAT", timeout=15)
            assert client.command(511, 2, 100_000) == 0  # SYSTEM_TIME at 10 Hz
            client.wait_for("SYSTEM_TIME")
            yield hil, client, hil.listen_address()[1]
        finally:
            client.close()


@dataclass
class Window:
    """What the client saw of the emulator in one wall-clock window (emulator clocks)."""

    odometry_hz: float
    pace: float
    """vehicle time / wall time"""
    heartbeats_us: list[int]
    """vehicle time at each HEARTBEAT"""


def _watch(client: Client, seconds: float) -> Window:
    """Read until the emulator's clock has passed ``seconds`` from now (the client may lag)."""
    clocks: list[tuple[float, float]] = []  # (emulator wall s, vehicle s) from SYSTEM_TIME
    stamps: set[int] = set()
    beats: list[int] = []
    start = time.time()
    deadline = time.monotonic() + seconds + 20.0
    while not clocks or clocks[-1][0] < start + seconds + 0.2:
        assert time.monotonic() < deadline, "the emulator's clock stopped"
        message = client.poll(0.01)
        kind = None if message is None else message.get_type()
        if kind == "SYSTEM_TIME":
            clocks.append((message.time_unix_usec * 1e-6, message.time_boot_ms * 1e-3))
        elif kind == "ODOMETRY":
            stamps.add(message.time_usec)
        elif kind == "HEARTBEAT":
            beats.append(client.vehicle_time_us)
    window = [(w, v) for w, v in clocks if start <= w <= start + seconds]
    if len(window) < 0.8 * seconds * 10:  # SYSTEM_TIME itself stalled: the emulator fell behind
        return Window(0.0, 0.0, beats)
    (wall0, vehicle0), (wall1, vehicle1) = window[0], window[-1]
    odometry = sum(vehicle0 < s * 1e-6 <= vehicle1 for s in stamps)
    return Window(odometry / (wall1 - wall0), (vehicle1 - vehicle0) / (wall1 - wall0), beats)


def _flooded(client: Client, port: int, kind: str) -> tuple[Window, Window, dict]:
    """(quiet second, flood window, the flooder's summary) of one flood of ``kind``."""
    quiet = _watch(client, QUIET_S)
    # niced: a real flood arrives from the network, not from a process that takes the
    # emulator's own CPU on a shared 2-core machine
    flood = subprocess.Popen([sys.executable, "-m", "atmo_deploy.hil.flood", kind, str(port),
                              str(FLOOD_S), str(RATE_HZ)], stdout=subprocess.PIPE, text=True,
                             preexec_fn=lambda: os.nice(19))
    try:
        assert flood.stdout.readline().strip() == "flooding"
        flooded = _watch(client, FLOOD_S)
        summary = json.loads(flood.communicate(timeout=30)[0])
    finally:
        if flood.poll() is None:
            flood.kill()
    print(f"{kind}: flood {summary['rate_hz']:.0f}/s; ODOMETRY {flooded.odometry_hz:.1f} Hz"
          f" (quiet {quiet.odometry_hz:.1f}), vehicle/wall {flooded.pace:.3f} (quiet"
          f" {quiet.pace:.3f})")
    return quiet, flooded, summary


def _kept_pace(quiet: Window, flooded: Window) -> bool:
    """ODOMETRY >= 95 Hz and vehicle/wall >= 0.95, or 95 % of a quiet second that was slower
    itself (a quiet window without clock samples counts as real time)."""
    quiet_hz, quiet_pace = quiet.odometry_hz or 100.0, quiet.pace or 1.0
    return (flooded.odometry_hz >= min(95.0, 0.95 * quiet_hz)
            and flooded.pace >= min(0.95, 0.95 * quiet_pace))


@pytest.mark.parametrize("kind", FLOOD_KINDS)
def test_flood_keeps_heartbeat_odometry_and_the_peer_rule(vehicle, kind):
    hil, client, port = vehicle
    quiet, flooded, summary = _flooded(client, port, kind)
    if not _kept_pace(quiet, flooded):  # one more try: the other engineers' jobs share the cores
        quiet, flooded, summary = _flooded(client, port, kind)
    beats = [*quiet.heartbeats_us, *flooded.heartbeats_us]
    gaps = [(b - a) * 1e-6 for a, b in itertools.pairwise(beats)]
    assert summary["rate_hz"] >= 0.25 * RATE_HZ, summary  # a flood even on a starved machine
    assert _kept_pace(quiet, flooded), (kind, flooded, quiet)  # >= 95 Hz, vehicle/wall >= 0.95
    assert len(gaps) >= 2 and max(gaps) <= 1.05, (kind, gaps)  # 1 Hz in vehicle time
    assert not STREAM_TYPES & set(summary["to_silent"]), summary  # replies only, never streams
    assert hil.process.poll() is None
