"""COMMAND_LONG / COMMAND_INT, SET_MODE, TIMESYNC and the (empty) mission protocol.

Every command addressed to this vehicle gets a COMMAND_ACK; refusals also get a STATUSTEXT.
Non-finite parameters: +-inf anywhere, or NaN in a parameter the command needs, are refused
(NaN is MAVLink's "use default" in the optional ones, e.g. takeoff's yaw/lat/lon/alt).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import TYPE_CHECKING, Any

from pymavlink.dialects.v20 import common as mavlink

from sim_vehicles.autopilot.px4_modes import (
    FlightMode,
    decode_arducopter_mode,
    decode_custom_mode,
    split_custom_mode,
)
from sim_vehicles.autopilot.state_machine import RESULT_ACCEPTED, RESULT_DENIED, Outcome
from sim_vehicles.mavlink import telemetry

if TYPE_CHECKING:
    from sim_vehicles.mavlink.endpoint import MavLink
    from sim_vehicles.mavlink.handler_context import VehicleContext

RESULT_UNSUPPORTED = mavlink.MAV_RESULT_UNSUPPORTED
FORCE_MAGIC = 21196
PX4_VERSION = (1 << 24) | (14 << 16) | (0 << 8) | 255  # 1.14.0 official
CAPABILITIES = (
    mavlink.MAV_PROTOCOL_CAPABILITY_MAVLINK2
    | mavlink.MAV_PROTOCOL_CAPABILITY_SET_ATTITUDE_TARGET
    | mavlink.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
    | mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT
    | mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE
    | mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_INT
)

Params = tuple[float, float, float, float, float, float, float]


def autopilot_version(v: VehicleContext) -> Any:
    """AUTOPILOT_VERSION with a uid unique per vehicle (0x53494D << 40 | sysid)."""
    uid = (0x53494D << 40) | v.sysid
    uid2 = [0] * 17 + [v.sysid]
    return mavlink.MAVLink_autopilot_version_message(
        CAPABILITIES, PX4_VERSION, 0, 0, 0, [0] * 8, [0] * 8, [0] * 8, 0, 0, uid, uid2
    )


def send_message_by_id(v: VehicleContext, link: MavLink, msg_id: int) -> bool:
    """Send one message on request; False if this vehicle cannot produce it."""
    if msg_id == telemetry.MSG_AUTOPILOT_VERSION:
        link.send(autopilot_version(v))
    elif msg_id == telemetry.MSG_HEARTBEAT:
        v.send_heartbeat(link)
    elif msg_id in telemetry.BUILDERS:
        v.send_stream(link, msg_id)
    else:
        return False
    return True


def _need_finite(p: Params, idx: tuple[int, ...]) -> bool:
    return all(math.isfinite(p[i - 1]) for i in idx)


def _cmd_arm(v: VehicleContext, link: MavLink, p: Params) -> Outcome:
    if not _need_finite(p, (1,)) or p[0] not in (0.0, 1.0):
        return Outcome(RESULT_DENIED, f"Arm/disarm: param1 must be 0 or 1, got {p[0]}")
    force = p[1] == FORCE_MAGIC
    return v.autopilot.request_arm(p[0] == 1.0, force, v.t_s, v.kin)


def _cmd_set_mode(v: VehicleContext, link: MavLink, p: Params) -> Outcome:
    if not _need_finite(p, (1, 2)):
        return Outcome(RESULT_DENIED, "DO_SET_MODE: NaN mode")
    sub = int(p[2]) if math.isfinite(p[2]) else 0
    if not int(p[0]) & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
        return Outcome(RESULT_DENIED, "DO_SET_MODE: only custom modes supported")
    mode = decode_arducopter_mode(int(p[1])) if v.ardupilot else decode_custom_mode(int(p[1]), sub)
    if mode is None:
        return Outcome(RESULT_UNSUPPORTED, f"DO_SET_MODE: mode {int(p[1])}/{sub} not flown here")
    if v.ardupilot and mode is FlightMode.HOLD:
        v.ardupilot_hold_number = int(p[1])
    return v.autopilot.request_mode(mode, v.t_s, v.kin)


def _cmd_takeoff(v: VehicleContext, link: MavLink, p: Params) -> Outcome:
    z_sp = None
    if math.isfinite(p[6]):  # PX4: param7 is the takeoff altitude AMSL [m]
        z_sp = -(p[6] - v.origin.alt_m)
    return v.autopilot.request_takeoff(z_sp, v.t_s, v.kin)


def _cmd_land(v: VehicleContext, link: MavLink, p: Params) -> Outcome:
    return v.autopilot.request_mode(FlightMode.LAND, v.t_s, v.kin)


def _cmd_loiter(v: VehicleContext, link: MavLink, p: Params) -> Outcome:
    return v.autopilot.request_mode(FlightMode.HOLD, v.t_s, v.kin)


def _cmd_request_message(v: VehicleContext, link: MavLink, p: Params) -> Outcome:
    if not _need_finite(p, (1,)):
        return Outcome(RESULT_DENIED, "REQUEST_MESSAGE: NaN message id")
    _ack(v, link, mavlink.MAV_CMD_REQUEST_MESSAGE, RESULT_ACCEPTED)  # ack first, as PX4
    if not send_message_by_id(v, link, int(p[0])):
        v.statustext(4, f"REQUEST_MESSAGE: message {int(p[0])} not supported", link, "req_msg")
    return Outcome(-1)


def _cmd_capabilities(v: VehicleContext, link: MavLink, p: Params) -> Outcome:
    _ack(v, link, mavlink.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES, RESULT_ACCEPTED)
    link.send(autopilot_version(v))
    return Outcome(-1)


def _cmd_set_interval(v: VehicleContext, link: MavLink, p: Params) -> Outcome:
    if not _need_finite(p, (1, 2)):
        return Outcome(RESULT_DENIED, "SET_MESSAGE_INTERVAL: NaN parameter")
    msg_id, interval_us = int(p[0]), p[1]
    if msg_id == telemetry.MSG_HEARTBEAT:
        v.heartbeat_interval_s = 1.0 if interval_us == 0 else max(0.05, interval_us * 1e-6)
        return Outcome(RESULT_ACCEPTED)
    if msg_id not in telemetry.BUILDERS:
        return Outcome(RESULT_UNSUPPORTED, f"SET_MESSAGE_INTERVAL: cannot stream {msg_id}")
    if 0 < interval_us < v.step_s * 1e6 * 0.999:
        v.statustext(6, f"Interval of {msg_id} limited to one step", link, "interval_clip")
        interval_us = v.step_s * 1e6
    v.schedules[link.name].set_interval_us(msg_id, interval_us)
    return Outcome(RESULT_ACCEPTED)


def _cmd_get_interval(v: VehicleContext, link: MavLink, p: Params) -> Outcome:
    msg_id = int(p[0]) if math.isfinite(p[0]) else -1
    iv = v.schedules[link.name].interval_s.get(msg_id)
    _ack(v, link, mavlink.MAV_CMD_GET_MESSAGE_INTERVAL, RESULT_ACCEPTED)
    us = 0 if iv is None else (-1 if iv <= 0 else round(iv * 1e6))
    link.send(mavlink.MAVLink_message_interval_message(max(msg_id, 0), us))
    return Outcome(-1)


def _cmd_user_1(v: VehicleContext, link: MavLink, p: Params) -> Outcome:
    """Disturbance force: param1..3 = north, east, down [N]; param4 > 0: for that many s."""
    if not _need_finite(p, (1, 2, 3)):
        return Outcome(RESULT_DENIED, "USER_1 (disturbance): NaN force")
    from sim_vehicles.autopilot.param_table import ParamError
    from sim_vehicles.mavlink.params_protocol import broadcast_param

    try:
        for name, value in zip(("SIM_DIST_FX", "SIM_DIST_FY", "SIM_DIST_FZ"), p[:3], strict=True):
            v.table.set(name, value)
            broadcast_param(v, name)
    except ParamError as exc:
        return Outcome(RESULT_DENIED, f"Disturbance refused: {exc}")
    v.dist_until_s = v.t_s + p[3] if math.isfinite(p[3]) and p[3] > 0 else math.inf
    v.statustext(6, f"Disturbance force N/E/D = {p[0]:g}, {p[1]:g}, {p[2]:g} N")
    return Outcome(RESULT_ACCEPTED)


_COMMANDS: dict[int, Callable[[VehicleContext, MavLink, Params], Outcome]] = {
    mavlink.MAV_CMD_COMPONENT_ARM_DISARM: _cmd_arm,
    mavlink.MAV_CMD_DO_SET_MODE: _cmd_set_mode,
    mavlink.MAV_CMD_NAV_TAKEOFF: _cmd_takeoff,
    mavlink.MAV_CMD_NAV_LAND: _cmd_land,
    mavlink.MAV_CMD_NAV_LOITER_UNLIM: _cmd_loiter,
    mavlink.MAV_CMD_REQUEST_MESSAGE: _cmd_request_message,
    mavlink.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES: _cmd_capabilities,
    mavlink.MAV_CMD_SET_MESSAGE_INTERVAL: _cmd_set_interval,
    mavlink.MAV_CMD_GET_MESSAGE_INTERVAL: _cmd_get_interval,
    mavlink.MAV_CMD_USER_1: _cmd_user_1,
}


def _ack(v: VehicleContext, link: MavLink, command: int, result: int) -> None:
    link.send(mavlink.MAVLink_command_ack_message(command, result, 0, 0, 0, 0))


def handle_command(v: VehicleContext, link: MavLink, command: int, p: Params) -> None:
    """Run one command and acknowledge it."""
    if any(math.isinf(x) for x in p):
        v.reject(link, "command_nonfinite", f"Command {command} refused: infinite parameter")
        _ack(v, link, command, RESULT_DENIED)
        return
    fn = _COMMANDS.get(command)
    if fn is None:
        v.counters.bump("command_unsupported", str(command))
        v.statustext(6, f"Command {command} unsupported", link, kind=f"cmd_unsup_{command}")
        _ack(v, link, command, RESULT_UNSUPPORTED)
        return
    out = fn(v, link, p)
    if out.result < 0:
        return  # already acknowledged
    if out.result != RESULT_ACCEPTED:
        kind = "command_nonfinite" if "NaN" in out.text else "command_refused"
        v.reject(link, kind, out.text or f"Command {command} refused")
    _ack(v, link, command, out.result)
    v.flush_autopilot_messages()


def _on_command_long(v: VehicleContext, link: MavLink, m: Any) -> None:
    p = (m.param1, m.param2, m.param3, m.param4, m.param5, m.param6, m.param7)
    handle_command(v, link, m.command, p)


def _on_command_int(v: VehicleContext, link: MavLink, m: Any) -> None:
    p = (m.param1, m.param2, m.param3, m.param4, float(m.x), float(m.y), m.z)
    handle_command(v, link, m.command, p)


def _on_set_mode(v: VehicleContext, link: MavLink, m: Any) -> None:
    # ArduCopter: custom_mode is the mode number; PX4: main/sub modes packed into it
    main, sub = (m.custom_mode, 0) if v.ardupilot else split_custom_mode(m.custom_mode)
    handle_command(
        v, link, mavlink.MAV_CMD_DO_SET_MODE, (float(m.base_mode), main, sub, 0, 0, 0, 0)
    )


def _on_timesync(v: VehicleContext, link: MavLink, m: Any) -> None:
    if m.tc1 == 0:  # a request: answer with our time [ns] and echo theirs
        link.send(mavlink.MAVLink_timesync_message(v.time_boot_ms * 1_000_000 + 1, m.ts1))


def _on_mission_request_list(v: VehicleContext, link: MavLink, m: Any) -> None:
    link.send(
        mavlink.MAVLink_mission_count_message(
            m.get_srcSystem(), m.get_srcComponent(), 0, getattr(m, "mission_type", 0)
        )
    )


def _on_mission_count(v: VehicleContext, link: MavLink, m: Any) -> None:
    result = mavlink.MAV_MISSION_ACCEPTED if m.count == 0 else mavlink.MAV_MISSION_UNSUPPORTED
    if m.count:
        v.reject(link, "mission_upload", "Mission upload refused: no mission support")
    link.send(
        mavlink.MAVLink_mission_ack_message(
            m.get_srcSystem(), m.get_srcComponent(), result, getattr(m, "mission_type", 0)
        )
    )


def _on_mission_clear_all(v: VehicleContext, link: MavLink, m: Any) -> None:
    link.send(
        mavlink.MAVLink_mission_ack_message(
            m.get_srcSystem(),
            m.get_srcComponent(),
            mavlink.MAV_MISSION_ACCEPTED,
            getattr(m, "mission_type", 0),
        )
    )


def _on_statustext(v: VehicleContext, link: MavLink, m: Any) -> None:
    """The onboard computer's STATUSTEXT (the agent's formation leg) relayed to the GCS as this
    vehicle's own, as PX4 forwards a companion's messages (MAV_x_FORWARD); a GCS's is ignored."""
    api, gcs = v.links
    if link is not api:
        v.counters.count("ignored_STATUSTEXT")
        return
    text = m.text.decode("ascii", "replace") if isinstance(m.text, bytes) else str(m.text)
    v.counters.count("relayed_STATUSTEXT")
    v.statustext(int(m.severity), text.rstrip("\x00"), gcs)


HANDLERS: dict[str, Callable[[VehicleContext, MavLink, Any], None]] = {
    "COMMAND_LONG": _on_command_long,
    "COMMAND_INT": _on_command_int,
    "SET_MODE": _on_set_mode,
    "TIMESYNC": _on_timesync,
    "MISSION_REQUEST_LIST": _on_mission_request_list,
    "MISSION_COUNT": _on_mission_count,
    "MISSION_CLEAR_ALL": _on_mission_clear_all,
    "STATUSTEXT": _on_statustext,
}
