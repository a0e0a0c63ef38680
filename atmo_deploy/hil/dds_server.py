"""The emulator's uXRCE-DDS side: what PX4 + MicroXRCEAgent put on DDS, per PX4 release.

``atmo-hil serve --dds`` runs it next to the MAVLink port (a ground station on MAVLink while the
companion is on DDS, as on a real vehicle). It imports the emulator core and subscribes to its
``on_step`` hook; the core knows nothing of it.

PX4's offboard rules for direct actuators, as the emulator applies them:

- ``fmu/in/offboard_control_mode`` (with ``direct_actuator``) is the stream's keep-alive;
  Offboard is accepted only while it is alive, and losing it for ``COM_OF_LOSS_T`` starts the
  ``COM_OBL_RC_ACT`` failsafe (the commander's rule).
- ``fmu/in/actuator_motors``: control[0..3] in PX4 order; NaN means stop. When only this stream
  stops while the keep-alive goes on, the motors keep their last value (PX4's documented
  behaviour; the runtime guards against it).
- Incoming ``timestamp`` 0 means "now"; other stamps are vehicle time (µs; PX4 subtracts the
  timesync offset, and the emulator's clock is the one the runtime synchronises to).
- Outgoing: odometry at 100 Hz, status and land detector at 5 Hz, stamped in vehicle time.

ATMO's tilt is not a PX4 output: ``rt/atmo/tilt_command`` and ``rt/atmo/tilt_angle``
(atmo_msgs) stand in for the companion's tilt driver.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from atmo_deploy.frames import enu_to_ned, flu_to_frd, quat_enu_flu_to_ned_frd_one
from atmo_deploy.hil.commander import ORIGIN_ALTITUDE_AMSL
from atmo_deploy.px4 import topics as px4_topics
from atmo_deploy.px4.commands import FORCE_DISARM, CommandId, CommandResult
from atmo_deploy.px4.modes import (
    ARMING_STATE_ARMED,
    ARMING_STATE_DISARMED,
    LandedState,
    mode_from_command,
)

if TYPE_CHECKING:
    from atmo_deploy.hil.emulator import Emulator

SYSTEM_ID = 1
COMPONENT_ID = 1
BATTERY_VOLTAGE_V = 16.0
#: Outgoing topics and their periods (µs of vehicle time), as PX4's dds_topics.yaml rates.
PERIODS_US = {
    "odometry": 10_000,
    "status": 200_000,
    "land_detected": 200_000,
    "local_position": 20_000,
    "timesync": 100_000,
    "battery": 1_000_000,
    "esc_status": 10_000,
    "actuator_motors": 10_000,
    "tilt_angle": 10_000,
}
_NAN = math.nan


@dataclass(frozen=True)
class DdsServerConfig:
    """How the DDS side runs.

    Attributes:
        domain: DDS domain id (PX4's UXRCE_DDS_DOM_ID).
        release: the PX4 release whose topic names and layouts are served.
        namespace: topic namespace (PX4's UXRCE_DDS_NS_IDX / agent namespace), or None.
        config: Cyclone DDS configuration XML, or None for the process's CYCLONEDDS_URI.
        offboard_mode_lost_at_s: fault: from this vehicle time (s) on, incoming
            OffboardControlMode samples are lost (as if the bridge dropped that topic).
    """

    domain: int = 0
    release: str = "1.18"
    namespace: str | None = None
    config: str | None = None
    offboard_mode_lost_at_s: float | None = None


class DdsServer:
    """Serves ``emulator`` on DDS; call :meth:`attach`, then it runs on every physics step."""

    def __init__(self, config: DdsServerConfig) -> None:
        # cyclonedds loads with the DDS side only, not with every `atmo-hil serve` (0.2 s)
        from atmo_deploy.px4.dds import DdsNode, qos_set, topic_zero

        self.config = config
        release, ns = px4_topics.check_release(config.release), config.namespace
        self.node = DdsNode(config.domain, config.config)
        self.stats = self.node.stats
        qos = qos_set()

        def reader(topic: px4_topics.Px4Topic | px4_topics.AtmoTopic) -> Any:
            return self.node.reader(topic, release, ns, qos.px4_in_reader)

        def writer(topic: px4_topics.Px4Topic | px4_topics.AtmoTopic) -> Any:
            return self.node.writer(topic, release, ns, qos.px4_out_writer)

        self._handlers: list[tuple[Any, Callable[[Emulator, Any], None]]] = [
            (reader(px4_topics.OFFBOARD_CONTROL_MODE), self._offboard_control_mode),
            (reader(px4_topics.ACTUATOR_MOTORS_IN), self._actuator_motors),
            (reader(px4_topics.VEHICLE_COMMAND), self._vehicle_command),
            (reader(px4_topics.VEHICLE_THRUST_SETPOINT), self._thrust_setpoint),
            (reader(px4_topics.TILT_COMMAND), self._tilt_command),
        ]
        self._writers = {
            "odometry": writer(px4_topics.VEHICLE_ODOMETRY),
            "status": writer(px4_topics.VEHICLE_STATUS),
            "ack": writer(px4_topics.VEHICLE_COMMAND_ACK),
            "land_detected": writer(px4_topics.VEHICLE_LAND_DETECTED),
            "local_position": writer(px4_topics.VEHICLE_LOCAL_POSITION),
            "timesync": writer(px4_topics.TIMESYNC_STATUS),
            "battery": writer(px4_topics.BATTERY_STATUS),
            "esc_status": writer(px4_topics.ESC_STATUS),
            "actuator_motors": writer(px4_topics.ACTUATOR_MOTORS_OUT),
            "tilt_angle": writer(px4_topics.TILT_ANGLE),
        }
        self._esc_slots = len(topic_zero(px4_topics.ESC_STATUS, release).esc)
        self._esc_counter = 0
        self._next_us = dict.fromkeys(PERIODS_US, 0)
        self._last_landed: bool | None = None
        self._last_tilt_us = -1

    @property
    def topic_names(self) -> list[str]:
        """The DDS topic names served (in and out)."""
        names = [reader.name for reader, _ in self._handlers]
        return names + [writer.name for writer in self._writers.values()]

    def attach(self, emulator: Emulator) -> None:
        """Run on every physics step of ``emulator``."""
        emulator.on_step.append(self.service)

    def close(self) -> None:
        """Leave the DDS domain (idempotent)."""
        self.node.close()

    # ----------------------------------------------------------------- every step
    def service(self, emulator: Emulator) -> None:
        """Take what arrived, then publish what is due (nothing inside a telemetry dropout)."""
        for reader, handle in self._handlers:
            for sample, _ in reader.take():
                self.stats["received"] += 1
                handle(emulator, sample)
        if not emulator.telemetry_blocked():
            self._publish_due(emulator)

    def _due(self, name: str, now_us: int) -> bool:
        if now_us < self._next_us[name]:
            return False
        period = PERIODS_US[name]
        self._next_us[name] = max(self._next_us[name] + period, now_us - now_us % period)
        return True

    def _send(self, name: str, fields: dict[str, Any]) -> None:
        self._writers[name].write_fields(fields)
        self.stats["sent"] += 1

    def _publish_due(self, emulator: Emulator) -> None:
        now = emulator.time_us
        if self._due("odometry", now):
            self._odometry(emulator)
        if self._due("local_position", now):
            self._local_position(emulator)
        if self._due("status", now):
            self._status(emulator)
        landed = emulator.commander.landed_state is LandedState.ON_GROUND
        if self._due("land_detected", now) or landed != self._last_landed:
            self._land_detected(emulator, landed)
        if self._due("timesync", now):
            self._timesync(emulator)
        if self._due("battery", now):
            self._battery(emulator)
        if self._due("esc_status", now):
            self._esc_status(emulator)
        if self._due("actuator_motors", now):
            self._actuator_motors_out(emulator)
        encoder = emulator.encoder
        encoder_us = round(encoder.time_s * 1e6)
        if encoder_us != self._last_tilt_us and self._due("tilt_angle", now):
            self._last_tilt_us = encoder_us
            self._send("tilt_angle", {"timestamp": now, "timestamp_sample": encoder_us,
                                      "angle": float(encoder.angle)})

    # ----------------------------------------------------------------- incoming
    def _stamp_s(self, emulator: Emulator, stamp_us: int) -> float:
        """PX4's rule: 0 = now; else the stamp (vehicle µs), never later than now."""
        if stamp_us <= 0:
            return emulator.time_s
        return min(stamp_us * 1e-6, emulator.time_s)

    def _offboard_control_mode(self, emulator: Emulator, sample: Any) -> None:
        lost_at = self.config.offboard_mode_lost_at_s
        if lost_at is not None and emulator.time_s >= lost_at:
            self.stats["offboard_mode_lost"] += 1
            return
        if not sample.direct_actuator:
            self.stats["ignored"] += 1
            return
        emulator.commander.offboard_alive(self._stamp_s(emulator, int(sample.timestamp)))

    def _actuator_motors(self, emulator: Emulator, sample: Any) -> None:
        motors = np.array(sample.control[:4], dtype=float)
        stamp_us = round(self._stamp_s(emulator, int(sample.timestamp)) * 1e6)
        emulator.commander.offboard_motors(motors, stamp_us)
        if emulator.log is not None:
            controls = np.concatenate([np.nan_to_num(motors),
                                       emulator.commander.offboard_controls[4:5]])
            emulator.log.record_command(emulator.time_us, stamp_us, controls)

    def _thrust_setpoint(self, emulator: Emulator, sample: Any) -> None:
        self.stats["thrust_setpoints"] += 1  # the land detector reads the applied motors

    def _tilt_command(self, emulator: Emulator, sample: Any) -> None:
        emulator.commander.offboard_tilt(float(sample.rate))

    def _vehicle_command(self, emulator: Emulator, sample: Any) -> None:
        if int(sample.target_system) not in (0, SYSTEM_ID):
            self.stats["ignored"] += 1
            return
        result = self._run_command(emulator, int(sample.command),
                                   [float(sample.param1), float(sample.param2),
                                    float(sample.param3), float(sample.param4),
                                    float(sample.param5), float(sample.param6),
                                    float(sample.param7)])
        self._send("ack", {"timestamp": emulator.time_us, "command": int(sample.command),
                           "result": int(result), "target_system": int(sample.source_system),
                           "target_component": int(sample.source_component),
                           "from_external": False})

    @staticmethod
    def _run_command(emulator: Emulator, command: int, p: list[float]) -> int:
        commander, now, estimate = emulator.commander, emulator.time_s, emulator.estimate
        if command == CommandId.COMPONENT_ARM_DISARM:
            force = p[1] == FORCE_DISARM
            if p[0] == 1.0:
                return commander.arm(now, estimate, force)
            if p[0] == 0.0:
                return commander.disarm(force)
            return CommandResult.DENIED
        if command == CommandId.DO_SET_MODE:
            custom = math.isfinite(p[0]) and int(p[0]) & 1
            mode = mode_from_command(p[1], p[2]) if custom else None
            if mode is None:
                return CommandResult.DENIED
            return commander.set_mode(mode, now, estimate)
        if command == CommandId.NAV_TAKEOFF:
            return commander.takeoff(p[6], now, estimate)
        if command == CommandId.NAV_LAND:
            return commander.land(now, estimate)
        return CommandResult.UNSUPPORTED

    # ----------------------------------------------------------------- outgoing
    # Samples are field dicts (missing fields 0) encoded by the precompiled codec of the same
    # .msg files: cyclonedds' generic serializer costs ~1.7 ms for the nested EscStatus.
    def _odometry(self, emulator: Emulator) -> None:
        estimate = emulator.estimate
        if estimate is None:
            return
        self._send("odometry", {
            "timestamp": emulator.time_us, "timestamp_sample": round(estimate.time_s * 1e6),
            "pose_frame": 1, "velocity_frame": 1,  # NED
            "position": enu_to_ned(estimate.position_enu).tolist(),
            "q": [float(v) for v in quat_enu_flu_to_ned_frd_one(estimate.quat_enu_flu)],
            "velocity": enu_to_ned(estimate.velocity_enu).tolist(),
            "angular_velocity": flu_to_frd(estimate.rates_flu).tolist(),
            "position_variance": estimate.position_var[[1, 0, 2]].tolist(),
            "orientation_variance": np.asarray(estimate.attitude_var, float).tolist(),
            "velocity_variance": estimate.velocity_var[[1, 0, 2]].tolist(),
            "reset_counter": int(estimate.reset_counter) & 0xFF,
            "quality": 100 if estimate.ready else 0})

    def _local_position(self, emulator: Emulator) -> None:
        estimate = emulator.estimate
        if estimate is None:
            return
        x, y, z = enu_to_ned(estimate.position_enu).tolist()
        vx, vy, vz = enu_to_ned(estimate.velocity_enu).tolist()
        valid = bool(estimate.ready)
        self._send("local_position", {
            "timestamp": emulator.time_us, "timestamp_sample": round(estimate.time_s * 1e6),
            "x": x, "y": y, "z": z, "vx": vx, "vy": vy, "vz": vz, "xy_valid": valid,
            "z_valid": valid, "v_xy_valid": valid, "v_z_valid": valid, "xy_global": True,
            "z_global": True, "ref_alt": ORIGIN_ALTITUDE_AMSL, "ref_timestamp": 1})

    def _status(self, emulator: Emulator) -> None:
        commander = emulator.commander
        self._send("status", {
            "timestamp": emulator.time_us,
            "arming_state": ARMING_STATE_ARMED if commander.armed else ARMING_STATE_DISARMED,
            "nav_state": commander.mode.nav_state,
            "nav_state_user_intention": commander.mode.nav_state,
            "failsafe": bool(commander.failsafe),
            "pre_flight_checks_pass": bool(emulator.estimate is not None
                                           and emulator.estimate.ready),
            "system_id": SYSTEM_ID, "component_id": COMPONENT_ID,
            "vehicle_type": 1})  # rotary wing

    def _land_detected(self, emulator: Emulator, landed: bool) -> None:
        self._last_landed = landed
        self._send("land_detected", {"timestamp": emulator.time_us, "landed": landed,
                                     "maybe_landed": landed, "ground_contact": landed})

    def _timesync(self, emulator: Emulator) -> None:
        self._send("timesync", {"timestamp": emulator.time_us,
                                "remote_timestamp": emulator.time_us,
                                "source_protocol": 2})  # DDS

    def _battery(self, emulator: Emulator) -> None:
        self._send("battery", {"timestamp": emulator.time_us, "connected": True,
                               "voltage_v": BATTERY_VOLTAGE_V, "remaining": 1.0,
                               "cell_count": 4})

    def _esc_status(self, emulator: Emulator) -> None:
        now = emulator.time_us
        rpm = emulator.physics.esc_rpm()
        self._esc_counter = (self._esc_counter + 1) & 0xFFFF
        reports: list[dict] = [{"timestamp": now, "esc_rpm": round(float(value)),
                                "esc_voltage": BATTERY_VOLTAGE_V,
                                "actuator_function": 101 + index}  # Motor 1..4
                               for index, value in enumerate(rpm)]
        online = (1 << len(rpm)) - 1
        self._send("esc_status", {
            "timestamp": now, "counter": self._esc_counter, "esc_count": len(rpm),
            "esc_online_flags": online,
            "esc_armed_flags": online if emulator.commander.armed else 0,
            "esc": reports + [{}] * (self._esc_slots - len(reports))})

    def _actuator_motors_out(self, emulator: Emulator) -> None:
        applied = [float(v) for v in emulator.physics.applied_motors]
        self._send("actuator_motors", {
            "timestamp": emulator.time_us, "timestamp_sample": emulator.time_us,
            "control": applied + [_NAN] * (12 - len(applied))})


# --------------------------------------------------------------------- atmo-hil serve
def add_dds_arguments(parser: Any) -> None:
    """``atmo-hil serve`` options of the DDS side."""
    group = parser.add_argument_group("uXRCE-DDS (PX4 >= 1.15 + MicroXRCEAgent, docs/dds.md)")
    group.add_argument("--dds", action="store_true",
                       help="also serve the vehicle on DDS as PX4's uXRCE-DDS bridge does")
    group.add_argument("--dds-domain", type=int, default=None, metavar="N",
                       help="DDS domain (default: ROS_DOMAIN_ID, else 0)")
    group.add_argument("--dds-namespace", default=None, metavar="NS",
                       help="topic namespace (rt/NS/fmu/...), as PX4's UXRCE_DDS_NS_IDX")
    group.add_argument("--px4", default=px4_topics.RELEASES[-1], choices=px4_topics.RELEASES,
                       help="PX4 release whose topic names and layouts are served "
                            f"(default {px4_topics.RELEASES[-1]})")
    group.add_argument("--dds-offboard-mode-lost-at", type=float, default=None, metavar="S",
                       help="fault: lose incoming OffboardControlMode from vehicle time S on")


def attach_dds(args: Any, emulator: Emulator) -> DdsServer | None:
    """Start the DDS side when ``--dds`` was given. Without CYCLONEDDS_URI in the environment
    it stays on 127.0.0.1 (the loopback configuration of :mod:`atmo_deploy.px4.dds`)."""
    import os

    from atmo_deploy.errors import AtmoError
    from atmo_deploy.px4.dds import CONFIG_ENV, default_domain, loopback_config

    if not args.dds:
        if args.dds_domain is not None or args.dds_namespace is not None \
                or args.dds_offboard_mode_lost_at is not None:
            raise AtmoError("--dds-domain, --dds-namespace and --dds-offboard-mode-lost-at "
                            "need --dds")
        return None
    domain = default_domain() if args.dds_domain is None else args.dds_domain
    config = None if os.environ.get(CONFIG_ENV) else loopback_config()
    server = DdsServer(DdsServerConfig(domain=domain, release=args.px4,
                                       namespace=args.dds_namespace, config=config,
                                       offboard_mode_lost_at_s=args.dds_offboard_mode_lost_at))
    server.attach(emulator)
    return server


def dds_summary(server: DdsServer) -> str:
    """One line of the DDS side's counters."""
    stats = server.stats
    return (f"dds: px4 {server.config.release} domain {server.config.domain}, samples received "
            f"{stats.get('received', 0)}, bad {stats.get('bad_samples', 0)}, "
            f"sent {stats.get('sent', 0)}")
