"""A scripted stand-in for PX4 firmware (the one thing the runtime tests may mock).

Runs as its own process and speaks the docs/mavlink.md contract over UDP with pymavlink:
HEARTBEAT, SYS_STATUS, ODOMETRY at 100 Hz, the tilt DEBUG_VECT, EXTENDED_SYS_STATE, ACKs and
PARAM_VALUE echoes. Its "physics" is kinematic: take-off climbs at 1 m/s, Hold and Offboard
keep the position, Land descends at 0.5 m/s. It can stop sending HEARTBEAT after a vehicle
time, which the MuJoCo emulator cannot do, to test the heartbeat-loss monitor, and drift north
at a set speed in Offboard (a runaway the runtime's envelope monitor must catch). It sends
RC_CHANNELS with the pilot's hand-over switch (channel 9) on, and can flip it off at a time.

    python runtime_fake_px4.py PORT [--speed N] [--heartbeat-until T] [--odometry-hz F]
        [--offboard-drift M_S] [--rc-handover-off-at T] [--boot-time S]
"""

from __future__ import annotations

import argparse
import contextlib
import math
import os
import time

os.environ.setdefault("MAVLINK20", "1")
from pymavlink import mavutil

MAV = mavutil.mavlink
HOLD, TAKEOFF, LAND, OFFBOARD = 0x03040000, 0x02040000, 0x06040000, 0x00060000


class FakePx4:
    """The scripted vehicle; :meth:`step` does one pass of sending and receiving."""

    def __init__(self, port: int, speed: float, heartbeat_until: float,
                 odometry_hz: float, offboard_drift: float, rc_off_at: float,
                 boot_time: float, landed_state_lag: float = 0.0) -> None:
        self.conn = mavutil.mavlink_connection(f"udpout:127.0.0.1:{port}", source_system=1,
                                               source_component=1)
        self.speed, self.heartbeat_until, self.odometry_hz = speed, heartbeat_until, odometry_hz
        self.z_up, self.armed, self.mode, self.takeoff_alt = 0.0, False, HOLD, 1.25
        self.north, self.v_north, self.drift = 0.0, 0.0, offboard_drift
        self.rc_off_at, self.next_rc = rc_off_at, boot_time
        self.start = time.perf_counter() - boot_time / speed  # vehicle clock started earlier
        self.last = boot_time
        self.next_odometry = self.next_slow = boot_time
        self.rc_off_at += boot_time
        self.landed_state_lag, self.on_ground_from = landed_state_lag, 0.0
        self.heartbeat_until += boot_time

    def step(self) -> None:
        """Advance the kinematics, send what is due, answer what arrived."""
        now = (time.perf_counter() - self.start) * self.speed  # vehicle time (s)
        dt, self.last = now - self.last, now
        if self.armed and self.mode == TAKEOFF:
            self.z_up = min(self.takeoff_alt, self.z_up + 1.0 * dt)
            self.mode = HOLD if self.z_up >= self.takeoff_alt else self.mode
        elif self.armed and self.mode == OFFBOARD:
            self.v_north = self.drift
        elif self.armed and self.mode == LAND:
            self.z_up = max(0.0, self.z_up - 0.5 * dt)
            if self.z_up <= 0.0:  # disarms at once; the landed state may follow later
                self.armed, self.mode = False, HOLD
                self.on_ground_from = now + self.landed_state_lag
        if self.mode != OFFBOARD:
            self.v_north = 0.0
        self.north += self.v_north * dt
        self._send(now)
        while (msg := self.conn.recv_msg()) is not None:
            self._answer(msg)

    def _send(self, now: float) -> None:
        mav, t_us = self.conn.mav, int(now * 1e6)
        if now >= self.next_odometry:
            self.next_odometry += 1.0 / self.odometry_hz
            mav.odometry_send(t_us, MAV.MAV_FRAME_LOCAL_NED, MAV.MAV_FRAME_LOCAL_NED, self.north,
                              0.0, -self.z_up, [1.0, 0.0, 0.0, 0.0], self.v_north, 0.0, 0.0,
                              0.0, 0.0, 0.0,
                              [math.nan] * 21, [math.nan] * 21, 0,
                              MAV.MAV_ESTIMATOR_TYPE_AUTOPILOT, 100)
            mav.debug_vect_send(b"TILT", t_us, 0.0, 0.0, 0.0)
        if now >= self.next_rc:
            self.next_rc += 0.1
            switch = 1094 if now >= self.rc_off_at else 1934
            mav.rc_channels_send(int(now * 1e3), 9, *([1514] * 8), switch, *([0] * 9), 255)
        if now >= self.next_slow:
            self.next_slow += 1.0
            if now < self.heartbeat_until:
                base = MAV.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | (
                    MAV.MAV_MODE_FLAG_SAFETY_ARMED if self.armed else 0)
                mav.heartbeat_send(MAV.MAV_TYPE_QUADROTOR, MAV.MAV_AUTOPILOT_PX4, base,
                                   self.mode, MAV.MAV_STATE_ACTIVE if self.armed
                                   else MAV.MAV_STATE_STANDBY)
            health = MAV.MAV_SYS_STATUS_PREARM_CHECK
            mav.sys_status_send(health, health, health, 0, 16000, -1, 100, 0, 0, 0, 0, 0, 0)
            on_ground = self.z_up <= 0.0 and now >= self.on_ground_from
            mav.extended_sys_state_send(0, MAV.MAV_LANDED_STATE_ON_GROUND if on_ground
                                        else MAV.MAV_LANDED_STATE_IN_AIR)

    def _answer(self, msg) -> None:
        kind, mav = msg.get_type(), self.conn.mav
        if kind == "COMMAND_LONG":
            if msg.command == MAV.MAV_CMD_COMPONENT_ARM_DISARM:
                self.armed = msg.param1 == 1.0
            elif msg.command == MAV.MAV_CMD_NAV_TAKEOFF:
                self.mode = TAKEOFF
            elif msg.command == MAV.MAV_CMD_DO_SET_MODE:
                self.mode = (int(msg.param2) << 16) | (int(msg.param3) << 24)
            mav.command_ack_send(msg.command, MAV.MAV_RESULT_ACCEPTED)
        elif kind == "PARAM_SET":
            self.takeoff_alt = msg.param_value
            mav.param_value_send(msg.param_id.encode(), msg.param_value, msg.param_type, 1, 0)


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("port", type=int)
    parser.add_argument("--speed", type=float, default=1.0)
    parser.add_argument("--heartbeat-until", type=float, default=math.inf)
    parser.add_argument("--odometry-hz", type=float, default=100.0)
    parser.add_argument("--offboard-drift", type=float, default=0.0)
    parser.add_argument("--rc-handover-off-at", type=float, default=math.inf)
    parser.add_argument("--boot-time", type=float, default=0.0,
                        help="vehicle time at start (s); the other times count from it")
    parser.add_argument("--landed-state-lag", type=float, default=0.0,
                        help="after landing in Land, report ON_GROUND this long (vehicle s) "
                             "after the disarm")
    args = parser.parse_args()
    vehicle = FakePx4(args.port, args.speed, args.heartbeat_until, args.odometry_hz,
                      args.offboard_drift, args.rc_handover_off_at, args.boot_time,
                      args.landed_state_lag)
    while True:
        with contextlib.suppress(OSError):  # nobody listens yet (ICMP port unreachable)
            vehicle.step()
        time.sleep(0.0005)


if __name__ == "__main__":
    main()
