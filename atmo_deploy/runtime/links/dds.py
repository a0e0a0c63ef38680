"""The uXRCE-DDS link (cyclonedds, no ROS 2): :class:`DdsLink`, a
:class:`atmo_deploy.runtime.links.VehicleLink` for stock PX4 >= 1.15 behind MicroXRCEAgent.

In (companion -> PX4), every control tick: ``fmu/in/offboard_control_mode`` (direct_actuator
only; the keep-alive, streamed from before the switch to Offboard), ``fmu/in/actuator_motors``
(control[0..3] in PX4 order, the rest NaN) and ``fmu/in/vehicle_thrust_setpoint`` (so PX4's
land detector sees the thrust); commands on ``fmu/in/vehicle_command``. Out: odometry, status,
command acks, land detector, timesync, ESC status and the applied motors. The tilt rides on
``rt/atmo/tilt_command`` / ``rt/atmo/tilt_angle`` (atmo_msgs). Incoming stamps are left 0
("now" to PX4).

PX4 keeps the motors at their last value when ``actuator_motors`` stops while the keep-alive
goes on. The link guards against it: a watchdog thread sends NaN (stop) and NAV_LAND when no
actuator setpoint left for :data:`ACTUATOR_STALL_S` while streaming, and reports a
:class:`LinkFault`, on which the flight fails safe.

The release (topic names and layouts) is named (``--px4 1.16``) or discovered from the topic
names the vehicle publishes (``auto``); an undecidable or contradicting release is refused.
"""

from __future__ import annotations

import math
import threading
import time
from collections import deque
from collections.abc import Callable, Iterator
from typing import Any

import numpy as np

from atmo_deploy.errors import AtmoError
from atmo_deploy.frames import quat_to_matrix
from atmo_deploy.px4 import topics as px4_topics
from atmo_deploy.px4.commands import CommandId
from atmo_deploy.px4.dds import (
    DdsNode,
    fixed_size,
    qos_set,
    require_cyclonedds,
    same_layout_as_log,
    topic_zero,
)
from atmo_deploy.px4.modes import ARMING_STATE_ARMED, FlightMode, LandedState
from atmo_deploy.runtime.links import (
    LINKS,
    AppliedMotors,
    CommandAck,
    EscRpm,
    Heartbeat,
    Landed,
    LinkEvent,
    LinkFault,
    Odometry,
    SysStatus,
    TiltFeedback,
    VehicleLink,
    VehicleTime,
)

#: Our identity in VehicleCommand (as the MAVLink link: a companion computer).
SOURCE_SYSTEM = 245
SOURCE_COMPONENT = 191
TARGET_SYSTEM = 1
TARGET_COMPONENT = 1
#: Longest wall-time gap between actuator setpoints while streaming before the watchdog stops
#: the motors (s). Longer than a stale estimate (100 ms of vehicle time), so a telemetry cut is
#: reported as what it is.
ACTUATOR_STALL_S = 0.25
WATCHDOG_PERIOD_S = 0.025
VELOCITY_FRAME_BODY_FRD = 3
NUM_MOTOR_SLOTS = 12
_NAN = math.nan


def discover(node: DdsNode, requested: str, namespace: str | None, timeout_s: float,
             say: Callable[[str], None]) -> str:
    """The PX4 release to speak: ``requested`` checked against the topics the vehicle
    publishes, or found from them for ``auto``; AtmoError when undecidable or contradicted."""
    status_base = f"rt/{namespace.strip('/') + '/' if namespace else ''}" \
                  f"{px4_topics.VEHICLE_STATUS.name}"
    deadline = time.monotonic() + timeout_s
    seen: set[str] = set()
    while time.monotonic() < deadline:
        seen = {n for n in node.published_topics() if "/fmu/out/" in n or n.startswith("rt/fmu")}
        status_seen = any(n == status_base or n.startswith(status_base + "_v") for n in seen)
        if requested != "auto":
            if status_seen:
                if requested not in px4_topics.releases_matching(seen, namespace):
                    names = ", ".join(sorted(n for n in seen if n.startswith(status_base)))
                    fits = px4_topics.releases_matching(seen, namespace)
                    raise AtmoError(f"--px4 {requested} does not match the vehicle: it publishes "
                                    f"{names} (PX4 {' or '.join(fits) or 'unknown'})")
                return requested
        else:
            found = px4_topics.discover_release(seen, namespace)
            if found is not None:
                names = sorted(n for n in seen if n.startswith(status_base))
                say(f"PX4 release {found} found on DDS domain {node.domain} "
                    f"({', '.join(names)})")
                return found
        time.sleep(0.05)
    if requested != "auto":
        return requested  # no vehicle yet: the flight's connect step reports it
    fits = px4_topics.releases_matching(seen, namespace) if seen else []
    detail = f"topics fit {', '.join(fits)}" if seen else "no PX4 topics seen"
    raise AtmoError(f"cannot tell the PX4 release on DDS domain {node.domain} within "
                    f"{timeout_s:.0f} s ({detail}); name it with --px4")


class DdsLink(VehicleLink):
    """:class:`VehicleLink` over uXRCE-DDS.

    Args:
        domain: DDS domain (PX4's UXRCE_DDS_DOM_ID).
        namespace: PX4's topic namespace, or None.
        px4: ``auto`` or a release of :data:`atmo_deploy.px4.topics.RELEASES`.
        config: Cyclone DDS configuration XML (``--sim``: loopback), or None for the user's
            own (``CYCLONEDDS_URI``).
        discover_timeout_s: how long to wait for the vehicle's topics (wall s).
        say: where the discovery line goes.
    """

    name = "dds"

    def __init__(self, domain: int = 0, namespace: str | None = None, px4: str = "auto",
                 config: str | None = None, discover_timeout_s: float = 10.0,
                 say: Callable[[str], None] = print) -> None:
        require_cyclonedds()
        if px4 != "auto":
            px4_topics.check_release(px4)
        self._node = DdsNode(domain, config)
        try:
            self.release = discover(self._node, px4, namespace, discover_timeout_s, say)
        except AtmoError:
            self._node.close()
            raise
        self.domain, self.namespace = domain, namespace
        self.stats = self._node.stats
        self._open(self.release, namespace)
        self._tilt: TiltFeedback | None = None
        self._ref_alt: float | None = None
        self._z_ned: float | None = None
        self._faults: deque[LinkFault] = deque()
        self._lock = threading.Lock()
        self._streaming = False
        self._last_sent_s = 0.0
        self._closed = False
        self._watchdog = threading.Thread(target=self._watch, name="dds-actuator-watchdog",
                                          daemon=True)
        self._watchdog.start()

    def _open(self, release: str, ns: str | None) -> None:
        qos = qos_set()

        def reader(topic: Any) -> Any:
            return self._node.reader(topic, release, ns, qos.px4_out_reader)

        def writer(topic: Any) -> Any:
            return self._node.writer(topic, release, ns, qos.px4_in_writer)

        self._readers: list[tuple[Any, Callable[[Any, bytes, float], LinkEvent | None]]] = [
            (reader(px4_topics.VEHICLE_STATUS), self._status),
            (reader(px4_topics.VEHICLE_COMMAND_ACK), self._ack),
            (reader(px4_topics.VEHICLE_LAND_DETECTED), self._land_detected),
            (reader(px4_topics.VEHICLE_LOCAL_POSITION), self._local_position),
            (reader(px4_topics.TIMESYNC_STATUS), self._timesync),
            (reader(px4_topics.ESC_STATUS), self._esc_status),
            (reader(px4_topics.ACTUATOR_MOTORS_OUT), self._applied_motors),
            (reader(px4_topics.TILT_ANGLE), self._tilt_angle),
            (reader(px4_topics.VEHICLE_ODOMETRY), self._odometry),
        ]
        self._ocm_writer = writer(px4_topics.OFFBOARD_CONTROL_MODE)
        self._motor_writer = writer(px4_topics.ACTUATOR_MOTORS_IN)
        self._thrust_writer = writer(px4_topics.VEHICLE_THRUST_SETPOINT)
        self._command_writer = writer(px4_topics.VEHICLE_COMMAND)
        self._tilt_writer = writer(px4_topics.TILT_COMMAND)
        ocm = topic_zero(px4_topics.OFFBOARD_CONTROL_MODE, release)
        ocm.direct_actuator = True
        self._ocm_bytes = ocm.serialize()  # constant (timestamp 0 = now): encoded once
        # per tick: the precompiled codec of the same .msg files (3 us a sample, where
        # cyclonedds' generic serializer takes 8-23 us)
        self._stop_bytes = self._motor_writer.codec.encode(
            {"control": [_NAN] * NUM_MOTOR_SLOTS})
        #: size of the log's layout per type whose samples are logged as they came (the
        #: release's layout is the log's); RTPS padding is cut off
        self._raw_size = {name: fixed_size(name, release)
                          for name in ("VehicleOdometry", "ActuatorMotors", "EscStatus")
                          if same_layout_as_log(name, release)}

    # ------------------------------------------------------------------- receiving
    def poll(self, timeout_s: float) -> Iterator[LinkEvent]:
        deadline = time.perf_counter() + max(timeout_s, 0.0)
        while True:
            while self._faults:
                yield self._faults.popleft()
            delivered = False
            for reader, decode in self._readers:
                for sample, raw in reader.take():
                    event = decode(sample, raw, time.perf_counter())
                    delivered = True
                    if event is not None:
                        yield event
                    if isinstance(event, Heartbeat):
                        yield SysStatus(prearm_ok=bool(sample.pre_flight_checks_pass),
                                        received_s=event.received_s)
            remaining = deadline - time.perf_counter()
            if delivered or remaining <= 0.0:
                return
            time.sleep(min(remaining, 0.0005))

    def _status(self, sample: Any, raw: bytes, received_s: float) -> LinkEvent:
        return Heartbeat(armed=int(sample.arming_state) == ARMING_STATE_ARMED,
                         mode=FlightMode.from_nav_state(int(sample.nav_state)),
                         received_s=received_s)

    def _ack(self, sample: Any, raw: bytes, received_s: float) -> LinkEvent | None:
        if int(sample.target_system) not in (0, SOURCE_SYSTEM):
            return None
        return CommandAck(command=int(sample.command), result=int(sample.result),
                          received_s=received_s)

    def _land_detected(self, sample: Any, raw: bytes, received_s: float) -> LinkEvent:
        state = LandedState.ON_GROUND if sample.landed else LandedState.IN_AIR
        return Landed(state=state, received_s=received_s)

    def _local_position(self, sample: Any, raw: bytes, received_s: float) -> None:
        self._z_ned = float(sample.z) if sample.z_valid else None
        self._ref_alt = float(sample.ref_alt) if sample.z_global else None

    def _timesync(self, sample: Any, raw: bytes, received_s: float) -> LinkEvent:
        return VehicleTime(time_us=int(sample.timestamp), received_s=received_s)

    def _esc_status(self, sample: Any, raw: bytes, received_s: float) -> LinkEvent:
        count = min(int(sample.esc_count), len(sample.esc))
        rpm = np.array([float(sample.esc[i].esc_rpm) for i in range(count)])
        return EscRpm(time_us=int(sample.timestamp), rpm=rpm, received_s=received_s,
                      raw=self._raw("EscStatus", raw))

    def _applied_motors(self, sample: Any, raw: bytes, received_s: float) -> LinkEvent:
        return AppliedMotors(time_us=int(sample.timestamp),
                             controls=np.nan_to_num(np.array(sample.control[:4], dtype=float)),
                             received_s=received_s, raw=self._raw("ActuatorMotors", raw))

    def _tilt_angle(self, sample: Any, raw: bytes, received_s: float) -> None:
        self._tilt = TiltFeedback(time_us=int(sample.timestamp_sample or sample.timestamp),
                                  angle_rad=float(sample.angle), received_s=received_s)

    def _odometry(self, sample: Any, raw: bytes, received_s: float) -> LinkEvent:
        q = np.array(sample.q, dtype=float)
        velocity = np.array(sample.velocity, dtype=float)
        if int(sample.velocity_frame) == VELOCITY_FRAME_BODY_FRD:
            velocity = quat_to_matrix(q) @ velocity
        return Odometry(time_us=int(sample.timestamp_sample or sample.timestamp),
                        position_ned=np.array(sample.position, dtype=float),
                        quat_ned_frd=q, velocity_ned=velocity,
                        rates_frd=np.array(sample.angular_velocity, dtype=float),
                        received_s=received_s,
                        raw=self._raw("VehicleOdometry", raw))

    def _raw(self, msg_type: str, raw: bytes) -> bytes | None:
        """The sample's bytes for the log when its layout is the log's, else None."""
        size = self._raw_size.get(msg_type)
        return raw[:size] if size is not None else None

    # ------------------------------------------------------------------- sending
    def send_actuators(self, time_us: int, motors: np.ndarray) -> None:
        """OffboardControlMode (direct_actuator), ActuatorMotors and VehicleThrustSetpoint;
        ``timestamp`` 0 (now), ``timestamp_sample`` the state's vehicle time."""
        values = [float(m) for m in motors]
        stamp = max(int(time_us), 0)
        self._ocm_writer.write_raw(self._ocm_bytes)
        self._motor_writer.write_fields({
            "timestamp_sample": stamp,
            "control": values + [_NAN] * (NUM_MOTOR_SLOTS - len(values))})
        self._thrust_writer.write_fields({  # normalised thrust, body FRD
            "timestamp_sample": stamp, "xyz": [0.0, 0.0, -sum(values) / len(values)]})
        with self._lock:
            self._streaming = True
            self._last_sent_s = time.perf_counter()

    def stop_actuators(self) -> None:
        """ActuatorMotors all NaN (stop) at once; the keep-alive stops with the stream."""
        with self._lock:
            self._streaming = False
        self._send_stop()

    def _send_stop(self) -> None:
        self._motor_writer.write_raw(self._stop_bytes)  # encoded once: any thread sends it

    def send_tilt_rate(self, time_us: int, rate: float) -> None:
        self._tilt_writer.write_fields({"rate": float(rate)})

    def take_off(self, height_m: float) -> CommandId:
        """NAV_TAKEOFF with param7 = the AMSL altitude ``height_m`` above the vehicle (from
        VehicleLocalPosition ref_alt and z; NaN, i.e. PX4's MIS_TAKEOFF_ALT, when unknown)."""
        altitude = _NAN
        if self._ref_alt is not None and self._z_ned is not None:
            altitude = self._ref_alt - self._z_ned + float(height_m)
        return self._command(CommandId.NAV_TAKEOFF, _NAN, 0.0, 0.0, _NAN, _NAN, _NAN, altitude)

    def land(self) -> CommandId:
        """NAV_LAND where the vehicle is (position and altitude NaN)."""
        return self._command(CommandId.NAV_LAND, 0.0, 0.0, 0.0, _NAN, _NAN, _NAN, _NAN)

    def send_heartbeat(self) -> None:
        """Nothing: over DDS the OffboardControlMode stream is the companion's keep-alive."""

    def _command(self, command: CommandId, *params: float) -> CommandId:
        sample = topic_zero(px4_topics.VEHICLE_COMMAND, self.release)
        values = [float(p) for p in params] + [0.0] * (7 - len(params))
        (sample.param1, sample.param2, sample.param3, sample.param4, sample.param5,
         sample.param6, sample.param7) = values
        sample.command = int(command)
        sample.target_system, sample.target_component = TARGET_SYSTEM, TARGET_COMPONENT
        sample.source_system, sample.source_component = SOURCE_SYSTEM, SOURCE_COMPONENT
        sample.from_external = True
        self._command_writer.write(sample)
        return command

    def rejected_messages(self) -> dict[str, int]:
        """DDS samples on our topics that did not decode as their type (wrong size or
        encapsulation): counted and dropped."""
        bad = int(self.stats.get("bad_samples", 0))
        return {"bad DDS samples": bad} if bad else {}

    # ------------------------------------------------------------------- watchdog
    def _watch(self) -> None:
        """Stop the motors (NaN) and command Land when the actuator stream stalls."""
        while not self._closed:
            time.sleep(WATCHDOG_PERIOD_S)
            with self._lock:
                stalled_s = time.perf_counter() - self._last_sent_s
                fire = self._streaming and stalled_s > ACTUATOR_STALL_S
                if fire:
                    self._streaming = False
            if fire and not self._closed:
                self._send_stop()
                self.land()
                self._faults.append(LinkFault(
                    cause=f"actuator stream stalled for {stalled_s * 1e3:.0f} ms: motors "
                          "stopped (NaN) and Land commanded by the link's watchdog",
                    received_s=time.perf_counter()))

    def close(self) -> None:
        if not self._closed:
            self._closed = True
            self._watchdog.join(timeout=1.0)
            self._node.close()


LINKS["dds"] = DdsLink
