"""MAVProxy 1.8.75, a ground station nobody here wrote, drives ``atmo-hil serve`` headless:
connect (TIMESYNC ping), full parameter download (MAVLink FTP gets a NAK, so the fallback to
PARAM_REQUEST_LIST is immediate) compared with our own PARAM_REQUEST_LIST, PARAM_SET, a mode
change, arm, take-off, land and disarm, and no spurious warning ("fence breach") on its console.

MAVProxy is the emulator's configured remote (``--master=udpin:``); the test watches the vehicle
as a second, HEARTBEAT-identified peer. MAVProxy 1.8.75's ``mode NAME`` passes pymavlink's PX4
mode tuple where a number is expected (its own error), so the mode changes go as MAVProxy's
``long DO_SET_MODE 1 MAIN SUB``, which is what its PX4 users type. Its "Arming checks disabled"
line is MAVProxy's ArduPilot check (no ARMING_CHECK parameter); it prints it for PX4 too."""

import math
import queue
import re
import struct
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
from hil_harness import HOLD_MODE, PeerClient, running_emulator

pytestmark = pytest.mark.realtime

POSCTL_MODE = 196608
MAVPROXY = Path(sys.executable).with_name("mavproxy.py")


class MavProxy:
    """``mavproxy.py`` as a subprocess: commands on stdin, console lines collected."""

    def __init__(self, port: int, cwd: Path) -> None:
        self.process = subprocess.Popen(
            [sys.executable, str(MAVPROXY), f"--master=udpin:127.0.0.1:{port}", "--no-state"],
            stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
            bufsize=1, cwd=cwd)
        self.lines: list[str] = []
        self._queue: queue.Queue[str] = queue.Queue()
        threading.Thread(target=self._read, daemon=True).start()

    def _read(self) -> None:
        for line in self.process.stdout:
            self._queue.put(line.rstrip())

    def send(self, command: str) -> None:
        """Type one console command."""
        self.process.stdin.write(command + "\n")
        self.process.stdin.flush()

    def wait_line(self, pattern: str, timeout: float = 15.0, watch=None) -> re.Match:
        """The first new console line matching ``pattern``; ``watch()`` runs in between."""
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            if watch is not None:
                watch()
            try:
                line = self._queue.get(timeout=0.02)
            except queue.Empty:
                continue
            self.lines.append(line)
            if match := re.search(pattern, line):
                return match
        raise AssertionError(f"MAVProxy never printed {pattern!r}; got {self.lines[-15:]}")

    def close(self) -> None:
        self.process.terminate()
        try:
            self.process.wait(timeout=10)
        except subprocess.TimeoutExpired:
            self.process.kill()
            self.process.wait()


def _param_list(peer: PeerClient) -> dict[str, float]:
    peer.link.mav.param_request_list_send(1, 1)
    values: dict[str, float] = {}
    count = None
    while count is None or len(values) < count:
        message = peer.wait_for("PARAM_VALUE", timeout=5)
        count = message.param_count
        value = message.param_value
        if message.param_type == 6:  # INT32, PX4's bytewise encoding
            value = struct.unpack("<i", struct.pack("<f", value))[0]
        values[message.param_id] = value
    return values


@pytest.mark.skipif(not MAVPROXY.exists(), reason="mavproxy.py (the mavproxy package of the "
                    "test extras) is not installed beside this Python")
def test_mavproxy_connects_downloads_parameters_and_flies(tmp_path):
    with running_emulator(speed=3.0) as hil:
        peer = PeerClient(hil.listen_address())
        mavproxy = MavProxy(hil.port, tmp_path)
        try:
            peer.wait_ready()
            # ground-station rates, as PX4's normal GCS link streams (MAVProxy parses in Python
            # and falls behind at the onboard rates on a loaded machine): ESC, tilt and outputs
            # off, attitude and odometry at 10 Hz
            for msg_id, interval_us in ((291, -1), (250, -1), (375, -1), (31, 100_000),
                                        (331, 100_000)):
                assert peer.command(511, msg_id, interval_us) == 0
            mavproxy.wait_line(r"Detected vehicle 1:1", timeout=30)
            detected = time.monotonic()
            count = int(mavproxy.wait_line(r"Received (\d+) parameters", timeout=10).group(1))
            download_s = time.monotonic() - detected  # FTP NAK -> PARAM_REQUEST_LIST at once
            for attempt in range(3):  # MAVProxy's TIMESYNC round trip (one request each)
                mavproxy.send("ping")
                try:
                    mavproxy.wait_line(r"ping response: [\d.]+ms from=1/1", timeout=5)
                    break
                except AssertionError:
                    if attempt == 2:
                        raise
            ours = _param_list(peer)
            assert count == len(ours) == 7
            mavproxy.send("param show *")
            shown = {}
            for _ in ours:
                name, value = mavproxy.wait_line(r"([A-Z_]{4,16})\s+(-?[\d.e+-]+)$").groups()
                shown[name] = float(value)
            assert set(shown) == set(ours)
            for name, value in ours.items():
                assert math.isclose(shown[name], value, rel_tol=1e-6), (name, shown[name], value)

            mavproxy.send("param set MIS_TAKEOFF_ALT 1.5")
            mavproxy.send("param set COM_DISARM_LAND -1")  # no auto-disarm: MAVProxy disarms
            mavproxy.send("long DO_SET_MODE 1 3 0")  # POSCTL
            mavproxy.wait_line(r"DO_SET_MODE: ACCEPTED", watch=peer.poll)
            peer.wait_for("HEARTBEAT", lambda m: m.custom_mode == POSCTL_MODE)
            assert _param_list(peer)["MIS_TAKEOFF_ALT"] == 1.5
            assert _param_list(peer)["COM_DISARM_LAND"] == -1.0
            mavproxy.send("arm throttle")
            mavproxy.wait_line(r"COMPONENT_ARM_DISARM: ACCEPTED", watch=peer.poll)
            mavproxy.send("long NAV_TAKEOFF 0 0 0 nan 0 0 nan")  # NaN altitude: MIS_TAKEOFF_ALT
            mavproxy.wait_line(r"NAV_TAKEOFF: ACCEPTED", watch=peer.poll)
            hold = peer.wait_for("HEARTBEAT", lambda m: m.custom_mode == HOLD_MODE
                                 and m.base_mode & 128, timeout=20)
            assert hold is not None
            height = -peer.wait_for("LOCAL_POSITION_NED").z
            assert 1.4 < height < 1.7, height
            mavproxy.send("long NAV_LAND 0 0 0 nan 0 0 nan")
            mavproxy.wait_line(r"NAV_LAND: ACCEPTED", watch=peer.poll)
            peer.wait_for("EXTENDED_SYS_STATE", lambda m: m.landed_state == 1, timeout=20)
            mavproxy.send("disarm")
            mavproxy.wait_line(r"COMPONENT_ARM_DISARM: ACCEPTED", watch=peer.poll)
            peer.wait_for("HEARTBEAT", lambda m: not m.base_mode & 128, timeout=5)
            mavproxy.send("status EXTENDED_SYS_STATE")
            mavproxy.wait_line(r"landed_state : 1")
        finally:
            mavproxy.close()
            peer.close()
    console = "\n".join(mavproxy.lines)
    print(f"MAVProxy: {count} parameters {download_s:.2f} s after detection\n{console}")
    assert download_s < 5.0, download_s  # an FTP timeout would take longer
    for spurious in ("fence", "Traceback", "ftp open failed", "timeout", "ERROR"):
        assert spurious.lower() not in console.lower(), spurious
