"""What the agent's MAVLink link learns from its vehicle, and the request/answer exchanges.

``VehicleView`` is filled by the link's receive thread (HEARTBEAT, COMMAND_ACK, PARAM_VALUE,
GPS_GLOBAL_ORIGIN, HOME_POSITION, AUTOPILOT_VERSION, STATUSTEXT). ``Session`` runs commands
(COMMAND_LONG, retried, COMMAND_ACK checked), parameter reads/writes (PX4 bytewise or ArduPilot
C-cast integer encoding) and mode changes confirmed by HEARTBEAT, all waiting on the link's
Condition. The connection handshake built from these lives in ``mavlink_handshake.py``.
"""

from __future__ import annotations

import enum
import functools
import logging
import math
import struct
import threading
from collections import deque
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from typing import Any

from pymavlink.dialects.v20 import common as mavlink

from mavformation.geo import GeoPoint
from mavformation.ports import VehicleLinkError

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


class LinkError(VehicleLinkError):
    """The vehicle could not be reached, or refused a step; the message says which and why."""


class AutopilotKind(enum.Enum):
    """Which offboard dialect the link speaks."""

    PX4 = "px4"  # OFFBOARD, MPC_THR_HOVER, thrust normalised (linear)
    ARDUPILOT = "ardupilot"  # GUIDED_NOGPS, MOT_THST_HOVER, GUID_OPTIONS bit 3 (real thrust)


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


class Session:
    """Commands, parameters and mode changes over a link (caller's thread; blocking, bounded)."""

    def __init__(
        self,
        send: Callable[[Any], bool],
        cond: threading.Condition,
        view: VehicleView,
        clock: Callable[[], float],
        command_timeout_s: float,
        command_retries: int,
    ) -> None:
        self._send = send
        self._cond = cond
        self.lock = cond  # hold it to read ``view`` consistently
        self.view = view
        self._clock = clock
        self._command_timeout_s = command_timeout_s
        self._command_retries = command_retries
        self._command_lock = threading.Lock()
        self.bytewise = True  # integer parameter encoding; set by the handshake

    def wait(self, pred: Callable[[], bool], timeout_s: float) -> bool:
        """Wait (Condition held while testing) until ``pred()`` or the timeout; its last value."""
        with self._cond:
            return self._cond.wait_for(pred, max(0.0, timeout_s))

    def _acks_of(self, command: int) -> int:
        return self.view.acks.get(command, (0, 0))[1]

    def _acked_since(self, command: int, n: int) -> bool:
        return self._acks_of(command) > n

    def _target(self) -> tuple[int, int]:
        if self.view.sysid is None:
            raise LinkError("no vehicle heard yet: call connect() first")
        return self.view.sysid, self.view.compid

    # ------------------------------------------------------------------ commands
    def command(self, command: int, params: Sequence[float], timeout_s: float | None = None) -> int:
        """COMMAND_LONG (retried with rising ``confirmation``) -> the COMMAND_ACK result.

        IN_PROGRESS extends the wait. Raises LinkError when no ACK arrives."""
        p = [float(x) for x in params] + [0.0] * (7 - len(params))
        timeout = self._command_timeout_s if timeout_s is None else timeout_s
        sysid, compid = self._target()
        with self._command_lock:
            for attempt in range(self._command_retries + 1):
                with self._cond:
                    seen = self._acks_of(command)
                self._send(
                    mavlink.MAVLink_command_long_message(sysid, compid, command, attempt, *p)
                )
                deadline = self._clock() + timeout
                while True:
                    acked = functools.partial(self._acked_since, command, seen)
                    if not self.wait(acked, deadline - self._clock()):
                        break
                    with self._cond:
                        result, seen = self.view.acks[command]
                    if result != mavlink.MAV_RESULT_IN_PROGRESS:
                        return result
                    deadline = self._clock() + timeout  # IN_PROGRESS: the vehicle is working
        raise LinkError(
            f"{command_name(command)}: no COMMAND_ACK from vehicle {sysid} after "
            f"{self._command_retries + 1} tries of {timeout:g} s"
        )

    def require(self, command: int, params: Sequence[float], what: str) -> None:
        """:meth:`command`, raising LinkError unless ACCEPTED."""
        result = self.command(command, params)
        if result != mavlink.MAV_RESULT_ACCEPTED:
            raise LinkError(f"{what} refused: {result_name(result)}{self.view.last_words()}")

    def request_message(self, msg_id: int) -> None:
        """MAV_CMD_REQUEST_MESSAGE without waiting for its ACK (the message is the answer)."""
        sysid, compid = self._target()
        self._send(
            mavlink.MAVLink_command_long_message(
                sysid, compid, mavlink.MAV_CMD_REQUEST_MESSAGE, 0, msg_id, 0, 0, 0, 0, 0, 0
            )
        )

    # ------------------------------------------------------------------ parameters
    def read_params(
        self, required: Iterable[str], optional: Iterable[str], timeout_s: float, optional_s: float
    ) -> dict[str, float]:
        """Fresh values of the named parameters (PARAM_REQUEST_READ, re-asked every 0.5 s).

        Waits up to ``timeout_s`` for the required ones and ``optional_s`` for the others (a
        vehicle that lacks a parameter stays silent); raises LinkError if a required one is
        missing. Returns the decoded values of those that answered."""
        req, opt = list(required), list(optional)
        names = req + opt
        sysid, compid = self._target()
        with self._cond:
            for n in names:
                self.view.params.pop(n, None)
        t0 = self._clock()
        while True:
            with self._cond:
                missing = [n for n in names if n not in self.view.params]
            now = self._clock()
            missing_req = [n for n in missing if n in req]
            if not missing_req and (not missing or now - t0 >= optional_s):
                break
            if missing_req and now - t0 >= timeout_s:
                raise LinkError(
                    f"vehicle {sysid} did not report parameter(s) {', '.join(missing_req)} "
                    f"within {timeout_s:g} s"
                )
            for n in missing:
                self._send(
                    mavlink.MAVLink_param_request_read_message(sysid, compid, n.encode(), -1)
                )
            self.wait(lambda: all(n in self.view.params for n in names), 0.5)
        with self._cond:
            return {
                n: decode_param(*self.view.params[n], self.bytewise)
                for n in names
                if n in self.view.params
            }

    def param_type(self, name: str) -> int:
        with self._cond:
            return self.view.params[name][1] if name in self.view.params else 9

    def set_param(self, name: str, value: float, timeout_s: float) -> float:
        """PARAM_SET and wait for the echo; raises LinkError if the vehicle kept another value."""
        sysid, compid = self._target()
        ptype = self.param_type(name)
        wire = encode_param(value, ptype, self.bytewise)
        with self._cond:
            self.view.params.pop(name, None)
        deadline = self._clock() + timeout_s
        while self._clock() < deadline:
            self._send(mavlink.MAVLink_param_set_message(sysid, compid, name.encode(), wire, ptype))
            if self.wait(lambda: name in self.view.params, min(0.5, deadline - self._clock())):
                break
        with self._cond:
            echo = self.view.params.get(name)
        if echo is None:
            raise LinkError(f"PARAM_SET {name} = {value:g}: no PARAM_VALUE within {timeout_s:g} s")
        got = decode_param(*echo, self.bytewise)
        if not math.isclose(got, value, rel_tol=1e-6, abs_tol=1e-6):
            raise LinkError(
                f"PARAM_SET {name} = {value:g} refused: vehicle kept {got:g}"
                f"{self.view.last_words()}"
            )
        log.info("vehicle %d: %s set to %g", sysid, name, got)
        return got

    # ------------------------------------------------------------------ modes
    def set_mode(
        self,
        custom_main: int,
        custom_sub: int,
        is_mode: Callable[[int], bool],
        what: str,
        timeout_s: float,
    ) -> None:
        """MAV_CMD_DO_SET_MODE (custom mode), ACCEPTED, then a HEARTBEAT in that mode."""
        flags = float(mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED)
        self.require(mavlink.MAV_CMD_DO_SET_MODE, [flags, custom_main, custom_sub], what)
        self.wait_mode(is_mode, what, timeout_s)

    def wait_mode(self, is_mode: Callable[[int], bool], what: str, timeout_s: float) -> None:
        """Wait for a HEARTBEAT whose custom_mode satisfies ``is_mode`` (asks for one at once)."""
        self.request_message(MSG_HEARTBEAT)
        if not self.wait(lambda: is_mode(self.view.custom_mode), timeout_s):
            raise LinkError(
                f"{what}: accepted but the HEARTBEAT still shows custom_mode "
                f"0x{self.view.custom_mode:08x} after {timeout_s:g} s{self.view.last_words()}"
            )

    # ------------------------------------------------------------------ procedures
    def enter_offboard(self, kind: AutopilotKind, guided_mode: int, timeout_s: float) -> None:
        """PX4 OFFBOARD (custom main mode 6) or ArduPilot ``guided_mode`` (GUIDED_NOGPS 20)."""
        if kind is AutopilotKind.PX4:
            is_offboard = px4_mode_is(PX4_MAIN_OFFBOARD)
            self.set_mode(PX4_MAIN_OFFBOARD, 0, is_offboard, "OFFBOARD", timeout_s)
        else:
            is_guided = ardupilot_mode_is(guided_mode)
            self.set_mode(guided_mode, 0, is_guided, f"GUIDED_NOGPS ({guided_mode})", timeout_s)

    def arm(self, timeout_s: float, not_ready_s: float = 0.0) -> None:
        """MAV_CMD_COMPONENT_ARM_DISARM(1) until the HEARTBEAT shows armed (already armed: ok).

        A vehicle whose preflight checks do not pass yet (TEMPORARILY_REJECTED: PX4 "no heading
        reference" while its EKF settles after boot) is asked again every second for up to
        ``not_ready_s``; any other refusal ends at once."""
        with self._cond:
            if self.view.armed:
                return
        t_end = self._clock() + not_ready_s
        while True:
            result = self.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, [1.0])
            if result != mavlink.MAV_RESULT_TEMPORARILY_REJECTED or self._clock() >= t_end:
                break
            log.info("vehicle %s not ready to arm yet%s: asking again", self.view.sysid,
                     self.view.last_words())  # fmt: skip
            if self.wait(lambda: self.view.armed, 1.0):
                return
        self.request_message(MSG_HEARTBEAT)
        if not self.wait(lambda: self.view.armed, timeout_s):
            raise LinkError(
                f"arming: {result_name(result)} and the HEARTBEAT does not show armed"
                f"{self.view.last_words()}"
            )

    def hold(self, kind: AutopilotKind, hold_mode: int, timeout_s: float) -> None:
        """PX4 AUTO.LOITER (4/3) or ArduPilot ``hold_mode`` (LOITER 5)."""
        if kind is AutopilotKind.PX4:
            pred = px4_mode_is(PX4_MAIN_AUTO, PX4_SUB_LOITER)
            self.set_mode(PX4_MAIN_AUTO, PX4_SUB_LOITER, pred, "HOLD (AUTO.LOITER)", timeout_s)
        else:
            self.set_mode(
                hold_mode, 0, ardupilot_mode_is(hold_mode), f"mode {hold_mode}", timeout_s
            )

    def land(self, kind: AutopilotKind, land_mode: int, timeout_s: float) -> None:
        """MAV_CMD_NAV_LAND here, until the HEARTBEAT shows AUTO.LAND (ArduPilot: ``land_mode``)."""
        nan = math.nan
        self.require(mavlink.MAV_CMD_NAV_LAND, [0, 0, 0, nan, nan, nan, nan], "LAND")
        if kind is AutopilotKind.PX4:
            self.wait_mode(px4_mode_is(PX4_MAIN_AUTO, PX4_SUB_LAND), "LAND", timeout_s)
        else:
            self.wait_mode(ardupilot_mode_is(land_mode), "LAND", timeout_s)


def px4_mode_is(main: int, sub: int | None = None) -> Callable[[int], bool]:
    """Predicate on HEARTBEAT.custom_mode (PX4: main << 16 | sub << 24)."""

    def pred(custom_mode: int) -> bool:
        ok = (custom_mode >> 16) & 0xFF == main
        return ok and (sub is None or (custom_mode >> 24) & 0xFF == sub)

    return pred


def ardupilot_mode_is(number: int) -> Callable[[int], bool]:
    """Predicate on HEARTBEAT.custom_mode (ArduCopter: the mode number itself)."""
    return lambda custom_mode: custom_mode == number
