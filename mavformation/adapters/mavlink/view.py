"""What the agent's MAVLink link knows of its vehicle (``VehicleView``, filled by the receive
thread from HEARTBEAT, COMMAND_ACK, PARAM_VALUE, GPS_GLOBAL_ORIGIN, HOME_POSITION,
ATTITUDE_QUATERNION, AUTOPILOT_VERSION and STATUSTEXT) and the wire's small helpers: message ids,
parameter encodings (PX4 bytewise, ArduPilot C-cast), names of commands and results, flight-mode
predicates. The exchanges built on them: ``mavlink_session.py``.
"""

from __future__ import annotations

import logging
import math
import struct
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from pymavlink.dialects.v20 import common as mavlink

from mavlink_common.geo import GeoPoint

log = logging.getLogger(__name__)


MSG_HEARTBEAT = 0


MSG_LOCAL_POSITION_NED = 32


MSG_GPS_GLOBAL_ORIGIN = 49


MSG_AUTOPILOT_VERSION = 148


MSG_HOME_POSITION = 242


PX4_MAIN_AUTO, PX4_SUB_LOITER, PX4_SUB_LAND, PX4_MAIN_OFFBOARD = 4, 3, 6, 6


_INT_FORMATS = {  # MAV_PARAM_TYPE -> struct format of the integer in the float's first bytes
    mavlink.MAV_PARAM_TYPE_UINT8: "<B",
    mavlink.MAV_PARAM_TYPE_INT8: "<b",
    mavlink.MAV_PARAM_TYPE_UINT16: "<H",
    mavlink.MAV_PARAM_TYPE_INT16: "<h",
    mavlink.MAV_PARAM_TYPE_UINT32: "<I",
    mavlink.MAV_PARAM_TYPE_INT32: "<i",
}


def encode_param(value: float, param_type: int, bytewise: bool) -> float:
    """Number -> the float32 carried in PARAM_SET (bytewise: the integer's bytes)."""
    fmt = _INT_FORMATS.get(param_type)
    if fmt is None or not bytewise:
        return float(value)
    raw = struct.pack(fmt, int(value)).ljust(4, b"\x00")
    out: float = struct.unpack("<f", raw)[0]
    return out


def decode_param(wire_value: float, param_type: int, bytewise: bool) -> float:
    """Inverse of :func:`encode_param` for a received PARAM_VALUE."""
    fmt = _INT_FORMATS.get(param_type)
    if fmt is None:
        return float(wire_value)
    if not bytewise:
        return float(round(wire_value))
    raw = struct.pack("<f", wire_value)[: struct.calcsize(fmt)]
    return float(struct.unpack(fmt, raw)[0])


def statustext_message(text: str, severity: int = mavlink.MAV_SEVERITY_NOTICE) -> Any:
    """One STATUSTEXT of at most 50 ASCII characters (longer text is cut, not chunked)."""
    return mavlink.MAVLink_statustext_message(severity, text.encode("ascii", "replace")[:50])


def result_name(result: int) -> str:
    entry = mavlink.enums["MAV_RESULT"].get(result)
    return entry.name if entry is not None else f"MAV_RESULT {result}"


def command_name(command: int) -> str:
    entry = mavlink.enums["MAV_CMD"].get(command)
    return entry.name if entry is not None else f"command {command}"


def _text(raw: Any) -> str:
    if isinstance(raw, bytes | bytearray):
        raw = raw.decode("ascii", "replace")
    return str(raw).rstrip("\x00")


@dataclass
class VehicleView:
    """The vehicle as last heard; every field is guarded by the link's Condition."""

    sysid: int | None
    compid: int
    autopilot: int | None = None  # HEARTBEAT.autopilot (MAV_AUTOPILOT_*)
    mav_type: int | None = None
    base_mode: int = 0
    custom_mode: int = 0
    heartbeats: int = 0
    frames: int = 0  # valid frames accepted from the vehicle (any message)
    last_heartbeat_s: float | None = None  # link clock (monotonic wall)
    params: dict[str, tuple[float, int]] = field(default_factory=dict)  # name -> (wire, type)
    acks: dict[int, tuple[int, int]] = field(default_factory=dict)  # command -> (result, n)
    gps_origin: GeoPoint | None = None
    home: tuple[GeoPoint, tuple[float, float, float]] | None = None  # global, local NED [m]
    capabilities: int | None = None
    uid: int | None = None  # AUTOPILOT_VERSION.uid (sim-vehicles: SIM_UID_TAG << 40 | sysid)
    q_ned_frd: tuple[float, float, float, float] | None = None  # ATTITUDE_QUATERNION (w,x,y,z)
    statustexts: deque[str] = field(default_factory=lambda: deque(maxlen=10))

    @property
    def armed(self) -> bool:
        return bool(self.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED)

    def on_message(self, msg: Any, now_s: float, bump: Callable[[str, str], None]) -> None:
        """Update from one message of the vehicle (receive thread, Condition held)."""
        mtype = msg.get_type()
        if mtype == "HEARTBEAT":
            self.autopilot, self.mav_type = msg.autopilot, msg.type
            self.base_mode, self.custom_mode = msg.base_mode, msg.custom_mode
            self.heartbeats += 1
            self.last_heartbeat_s = now_s
        elif mtype == "COMMAND_ACK":
            n = self.acks.get(msg.command, (0, 0))[1]
            self.acks[msg.command] = (msg.result, n + 1)
        elif mtype == "PARAM_VALUE":
            self.params[_text(msg.param_id)] = (float(msg.param_value), int(msg.param_type))
        elif mtype == "GPS_GLOBAL_ORIGIN":
            g = _geo(msg.latitude, msg.longitude, msg.altitude, bump)
            if g is not None:
                self.gps_origin = g
        elif mtype == "HOME_POSITION":
            g = _geo(msg.latitude, msg.longitude, msg.altitude, bump)
            local = (float(msg.x), float(msg.y), float(msg.z))
            if g is not None and all(math.isfinite(c) for c in local):
                self.home = (g, local)
        elif mtype == "ATTITUDE_QUATERNION":
            q = (float(msg.q1), float(msg.q2), float(msg.q3), float(msg.q4))
            if all(math.isfinite(c) for c in q) and abs(math.hypot(*q) - 1.0) < 0.01:
                self.q_ned_frd = q
        elif mtype == "AUTOPILOT_VERSION":
            self.capabilities = int(msg.capabilities)
            self.uid = int(msg.uid)
        elif mtype == "STATUSTEXT":
            text = _text(msg.text)
            self.statustexts.append(text)
            log.info("vehicle %s says: %s", self.sysid, text)

    def last_words(self) -> str:
        """The vehicle's latest STATUSTEXT, for error messages."""
        return f' (vehicle said: "{self.statustexts[-1]}")' if self.statustexts else ""


def _geo(
    lat_e7: int, lon_e7: int, alt_mm: int, bump: Callable[[str, str], None]
) -> GeoPoint | None:
    try:
        return GeoPoint(lat_e7 * 1e-7, lon_e7 * 1e-7, alt_mm * 1e-3)
    except ValueError as exc:
        bump("bad_origin", str(exc))
        return None


def px4_mode_is(main: int, sub: int | None = None) -> Callable[[int], bool]:
    """Predicate on HEARTBEAT.custom_mode (PX4: main << 16 | sub << 24)."""

    def pred(custom_mode: int) -> bool:
        ok = (custom_mode >> 16) & 0xFF == main
        return ok and (sub is None or (custom_mode >> 24) & 0xFF == sub)

    return pred


def ardupilot_mode_is(number: int) -> Callable[[int], bool]:
    """Predicate on HEARTBEAT.custom_mode (ArduCopter: the mode number itself)."""
    return lambda custom_mode: custom_mode == number
