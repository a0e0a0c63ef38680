"""The runtime's own guard over DDS: when ``actuator_motors`` stops while the vehicle goes on
(PX4 would hold the last motor values), the link's watchdog stops the motors (NaN) and
commands Land at once, and the flight fails safe. The runtime flies in this process against
``atmo-hil serve --dds`` in its own."""

from __future__ import annotations

import time

import pytest
from conftest import POLICY

from atmo_deploy.control import Command, VehicleState
from atmo_deploy.flightlog import TOPICS, read_flight_log
from atmo_deploy.policy import RLController
from atmo_deploy.px4.dds import loopback_config
from atmo_deploy.runtime.links.dds import ACTUATOR_STALL_S, DdsLink
from atmo_deploy.runtime.recorder import FlightRecorder
from atmo_deploy.runtime.safety import SafetyLimits
from atmo_deploy.runtime.sequence import FlightSequence, FlyConfig
from atmo_deploy.vehicle import load_vehicle

pytestmark = [
    pytest.mark.realtime,
    pytest.mark.skipif(not POLICY.is_file(), reason=f"no shipped policy at {POLICY}"),
]
STALL_S = 1.0


class StallsOnce:
    """The shipped policy, except that its 20th tick blocks for :data:`STALL_S` wall seconds
    (a hung inference), so the actuator stream stops while the vehicle's telemetry goes on."""

    name = "stalls-once"

    def __init__(self) -> None:
        self.inner = RLController(POLICY)
        self.control_period = self.inner.control_period
        self.ticks = 0
        self.stalled_at: float | None = None

    def reset(self) -> None:
        self.inner.reset()

    def act(self, state: VehicleState) -> Command:
        self.ticks += 1
        if self.ticks == 20:
            self.stalled_at = time.perf_counter()
            time.sleep(STALL_S)
        return self.inner.act(state)


def test_stalled_actuator_stream_is_stopped_by_the_runtime(dds_emulator, tmp_path):
    truth = tmp_path / "truth.mcap"
    domain = dds_emulator("1.18", 1.0, "--log", str(truth))
    link = DdsLink(domain=domain, px4="1.18", config=loopback_config(), say=print)
    controller = StallsOnce()
    recorder = FlightRecorder(tmp_path / "flight.mcap")
    try:
        report = FlightSequence(link, controller, load_vehicle(None),
                                FlyConfig(limits=SafetyLimits(stale_estimate_s=0.3)), recorder,
                                say=print).run()
    finally:
        recorder.close()
        link.close()
    assert controller.stalled_at is not None
    assert report.failsafe is not None and "actuator stream stalled" in report.failsafe
    # landed_by is not asserted: in one fresh-clone suite run the vehicle had not reported
    # ON_GROUND when the sequence ended (passes alone); the rule under test is the stop and the
    # Land below, read from the vehicle's own log
    assert report.success is False
    # the vehicle's side, from its own log: the stop (all motors 0, NaN on the wire) and Land
    # reached it within the watchdog's limit of the last setpoint, while the runtime was blocked
    dds_emulator.stop_all()
    log = read_flight_log(truth)
    commands = [(m["timestamp"] * 1e-6, m["control"][:4]) for _, m in
                log.messages(TOPICS.actuator_motors_in)]
    stop_s = next(t for t, c in commands if not any(c))
    last_s = max(t for t, c in commands if any(c) and t < stop_s)
    land_s = next(m["timestamp"] * 1e-6 for _, m in log.messages(TOPICS.events)
                  if m["kind"] == "mode" and "AUTO.LAND" in m["detail"])
    # the limit, plus the watchdog's 25 ms period and a loaded machine's scheduling delay:
    # still well inside the 1 s the runtime stays blocked
    assert 0.0 < stop_s - last_s < ACTUATOR_STALL_S + 0.35
    assert stop_s <= land_s < last_s + STALL_S
