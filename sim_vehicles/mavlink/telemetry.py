"""Telemetry: a per-step snapshot of the vehicle, message builders, per-link stream schedules.

Builders use pymavlink's generated message classes only (no I/O here).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from pymavlink.dialects.v20 import common as mavlink

from mavlink_common.geo import GeoPoint, to_lat_lon_alt
from sim_vehicles.autopilot.rotations import Quat, Vec3, quat_to_euler_rad

MSG_HEARTBEAT = 0
MSG_SYS_STATUS = 1
MSG_GPS_RAW_INT = 24
MSG_ATTITUDE = 30
MSG_ATTITUDE_QUATERNION = 31
MSG_LOCAL_POSITION_NED = 32
MSG_GLOBAL_POSITION_INT = 33
MSG_GPS_GLOBAL_ORIGIN = 49
MSG_VFR_HUD = 74
MSG_ATTITUDE_TARGET = 83
MSG_AUTOPILOT_VERSION = 148
MSG_HOME_POSITION = 242
MSG_EXTENDED_SYS_STATE = 245

_SENSORS = (
    mavlink.MAV_SYS_STATUS_SENSOR_3D_GYRO
    | mavlink.MAV_SYS_STATUS_SENSOR_3D_ACCEL
    | mavlink.MAV_SYS_STATUS_SENSOR_3D_MAG
    | mavlink.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE
    | mavlink.MAV_SYS_STATUS_SENSOR_GPS
    | mavlink.MAV_SYS_STATUS_SENSOR_ANGULAR_RATE_CONTROL
    | mavlink.MAV_SYS_STATUS_SENSOR_ATTITUDE_STABILIZATION
    | mavlink.MAV_SYS_STATUS_SENSOR_YAW_POSITION
    | mavlink.MAV_SYS_STATUS_SENSOR_Z_ALTITUDE_CONTROL
    | mavlink.MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL
    | mavlink.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS
    | mavlink.MAV_SYS_STATUS_SENSOR_BATTERY
)


@dataclass(frozen=True)
class Snapshot:
    """Everything telemetry needs at one vehicle time; local NED frame of this vehicle."""

    time_boot_ms: int
    pos_ned_m: Vec3
    vel_ned_m_s: Vec3
    q_ned_frd: Quat
    omega_frd_rad_s: Vec3
    armed: bool
    custom_mode: int
    landed_state: int
    origin: GeoPoint
    home_ned_m: Vec3
    target_q_ned_frd: Quat
    target_rates_frd_rad_s: Vec3
    target_thrust_norm: float
    target_type_mask: int
    load_permille: int


def heartbeat(s: Snapshot, autopilot_type: int) -> Any:
    """HEARTBEAT: quadrotor, custom-mode flag always, SAFETY_ARMED when armed."""
    base = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    if s.armed:
        base |= mavlink.MAV_MODE_FLAG_SAFETY_ARMED
    if s.custom_mode >> 16 & 0xFF in (3, 4, 6):  # POSCTL, AUTO, OFFBOARD are guided-ish
        base |= mavlink.MAV_MODE_FLAG_STABILIZE_ENABLED | mavlink.MAV_MODE_FLAG_GUIDED_ENABLED
    status = mavlink.MAV_STATE_ACTIVE if s.armed else mavlink.MAV_STATE_STANDBY
    return mavlink.MAVLink_heartbeat_message(
        mavlink.MAV_TYPE_QUADROTOR, autopilot_type, base, s.custom_mode, status, 3
    )


def _global(s: Snapshot) -> tuple[int, int, int]:
    g = to_lat_lon_alt(s.origin, s.pos_ned_m)
    return round(g.lat_deg * 1e7), round(g.lon_deg * 1e7), round(g.alt_m * 1000.0)


def _heading_cdeg(q: Quat) -> int:
    return round(math.degrees(quat_to_euler_rad(q)[2]) % 360.0 * 100.0) % 36000


def _build_sys_status(s: Snapshot) -> Any:
    return mavlink.MAVLink_sys_status_message(
        _SENSORS, _SENSORS, _SENSORS, s.load_permille, 16800, -1, 100, 0, 0, 0, 0, 0, 0
    )


def _build_gps_raw_int(s: Snapshot) -> Any:
    lat, lon, alt = _global(s)
    v = s.vel_ned_m_s
    speed = math.hypot(v[0], v[1])
    cog = (
        round(math.degrees(math.atan2(v[1], v[0])) % 360.0 * 100.0) % 36000
        if speed > 0.1
        else 65535
    )
    return mavlink.MAVLink_gps_raw_int_message(
        s.time_boot_ms * 1000, 3, lat, lon, alt, 80, 120, round(speed * 100), cog, 14
    )


def _build_attitude(s: Snapshot) -> Any:
    r, p, y = quat_to_euler_rad(s.q_ned_frd)
    w = s.omega_frd_rad_s
    return mavlink.MAVLink_attitude_message(s.time_boot_ms, r, p, y, w[0], w[1], w[2])


def _build_attitude_quaternion(s: Snapshot) -> Any:
    q, w = s.q_ned_frd, s.omega_frd_rad_s
    return mavlink.MAVLink_attitude_quaternion_message(
        s.time_boot_ms, q[0], q[1], q[2], q[3], w[0], w[1], w[2]
    )


def _build_local_position_ned(s: Snapshot) -> Any:
    p, v = s.pos_ned_m, s.vel_ned_m_s
    return mavlink.MAVLink_local_position_ned_message(
        s.time_boot_ms, p[0], p[1], p[2], v[0], v[1], v[2]
    )


def _build_global_position_int(s: Snapshot) -> Any:
    lat, lon, alt = _global(s)
    rel = round((s.home_ned_m[2] - s.pos_ned_m[2]) * 1000.0)
    v = s.vel_ned_m_s
    return mavlink.MAVLink_global_position_int_message(
        s.time_boot_ms,
        lat,
        lon,
        alt,
        rel,
        round(v[0] * 100),
        round(v[1] * 100),
        round(v[2] * 100),
        _heading_cdeg(s.q_ned_frd),
    )


def _build_gps_global_origin(s: Snapshot) -> Any:
    o = s.origin
    return mavlink.MAVLink_gps_global_origin_message(
        round(o.lat_deg * 1e7),
        round(o.lon_deg * 1e7),
        round(o.alt_m * 1000.0),
        s.time_boot_ms * 1000,
    )


def _build_home_position(s: Snapshot) -> Any:
    h = s.home_ned_m
    g = to_lat_lon_alt(s.origin, h)
    return mavlink.MAVLink_home_position_message(
        round(g.lat_deg * 1e7),
        round(g.lon_deg * 1e7),
        round(g.alt_m * 1000.0),
        h[0],
        h[1],
        h[2],
        [1.0, 0.0, 0.0, 0.0],
        0.0,
        0.0,
        0.0,
        s.time_boot_ms * 1000,
    )


def _build_vfr_hud(s: Snapshot) -> Any:
    v = s.vel_ned_m_s
    alt = s.origin.alt_m - s.pos_ned_m[2]
    hdg = _heading_cdeg(s.q_ned_frd) // 100
    speed = math.hypot(v[0], v[1])
    return mavlink.MAVLink_vfr_hud_message(
        speed, speed, hdg, round(s.target_thrust_norm * 100), alt, -v[2]
    )


def _build_attitude_target(s: Snapshot) -> Any:
    q, r = s.target_q_ned_frd, s.target_rates_frd_rad_s
    return mavlink.MAVLink_attitude_target_message(
        s.time_boot_ms, s.target_type_mask, list(q), r[0], r[1], r[2], s.target_thrust_norm
    )


def _build_extended_sys_state(s: Snapshot) -> Any:
    return mavlink.MAVLink_extended_sys_state_message(mavlink.MAV_VTOL_STATE_MC, s.landed_state)


BUILDERS: dict[int, Callable[[Snapshot], Any]] = {
    MSG_SYS_STATUS: _build_sys_status,
    MSG_GPS_RAW_INT: _build_gps_raw_int,
    MSG_ATTITUDE: _build_attitude,
    MSG_ATTITUDE_QUATERNION: _build_attitude_quaternion,
    MSG_LOCAL_POSITION_NED: _build_local_position_ned,
    MSG_GLOBAL_POSITION_INT: _build_global_position_int,
    MSG_GPS_GLOBAL_ORIGIN: _build_gps_global_origin,
    MSG_VFR_HUD: _build_vfr_hud,
    MSG_ATTITUDE_TARGET: _build_attitude_target,
    MSG_HOME_POSITION: _build_home_position,
    MSG_EXTENDED_SYS_STATE: _build_extended_sys_state,
}
"""Streamable messages (HEARTBEAT and AUTOPILOT_VERSION are built by the vehicle)."""


def default_rates_hz(
    api: bool, lpos_hz: float, att_hz: float, gpos_hz: float, gcs_hz: float
) -> dict[int, float]:
    """Default stream rates [Hz] of the API (offboard) or GCS link."""
    if api:
        return {
            MSG_LOCAL_POSITION_NED: lpos_hz,
            MSG_ATTITUDE_QUATERNION: att_hz,
            MSG_ATTITUDE: att_hz,
            MSG_GLOBAL_POSITION_INT: gpos_hz,
            MSG_GPS_RAW_INT: 5.0,
            MSG_ATTITUDE_TARGET: 10.0,
            MSG_SYS_STATUS: 1.0,
            MSG_EXTENDED_SYS_STATE: 1.0,
            MSG_HOME_POSITION: 0.5,
            MSG_GPS_GLOBAL_ORIGIN: 0.5,
        }
    return {
        MSG_LOCAL_POSITION_NED: gcs_hz,
        MSG_ATTITUDE: gcs_hz,
        MSG_ATTITUDE_QUATERNION: gcs_hz / 2,
        MSG_GLOBAL_POSITION_INT: gcs_hz,
        MSG_GPS_RAW_INT: 2.0,
        MSG_VFR_HUD: 4.0,
        MSG_ATTITUDE_TARGET: 2.0,
        MSG_SYS_STATUS: 1.0,
        MSG_EXTENDED_SYS_STATE: 1.0,
        MSG_HOME_POSITION: 0.5,
        MSG_GPS_GLOBAL_ORIGIN: 0.5,
    }


class StreamSchedule:
    """Which streamed messages are due at vehicle time ``t_s``; intervals in seconds (0 = off)."""

    def __init__(self, rates_hz: dict[int, float]) -> None:
        self.defaults_hz = dict(rates_hz)
        self.interval_s: dict[int, float] = {}
        self._next_s: dict[int, float] = {}
        for msg_id, hz in rates_hz.items():
            self.set_rate_hz(msg_id, hz)

    def set_rate_hz(self, msg_id: int, hz: float) -> None:
        """Set the rate of one stream (0 disables)."""
        self.interval_s[msg_id] = 1.0 / hz if hz > 0.0 else 0.0
        self._next_s[msg_id] = -math.inf

    def set_interval_us(self, msg_id: int, interval_us: float) -> None:
        """SET_MESSAGE_INTERVAL semantics: -1 disable, 0 default, > 0 interval [us]."""
        if interval_us == 0:
            self.set_rate_hz(msg_id, self.defaults_hz.get(msg_id, 0.0))
        elif interval_us < 0:
            self.set_rate_hz(msg_id, 0.0)
        else:
            self.set_rate_hz(msg_id, 1e6 / interval_us)

    def due(self, t_s: float) -> list[int]:
        """Message ids due at ``t_s``; advances their next due time."""
        out = []
        for msg_id, iv in self.interval_s.items():
            if iv <= 0.0:
                continue
            nxt = self._next_s[msg_id]
            if t_s + 1e-9 >= nxt:
                out.append(msg_id)
                nxt = nxt + iv if nxt + iv > t_s else t_s + iv
                self._next_s[msg_id] = nxt
        return out
