"""The connection handshake of the agent's MAVLink link (see docs/agent_mavlink.md).

1. HEARTBEAT from the vehicle -> its sysid (locked) and the autopilot kind (PX4 / ArduPilot).
2. AUTOPILOT_VERSION (REQUEST_MESSAGE, optional) -> integer parameter encoding (bytewise / C cast).
3. Parameters: the hover thrust (MPC_THR_HOVER or MOT_THST_HOVER, unless configured) -> the
   thrust scale; optional GUID_OPTIONS and the simulator's SIM_LOCKSTEP / SIM_STEP_MS /
   SIM_THR_SEMANTIC -> lockstep and the thrust meaning, which is made to match what the link
   sends (PX4: normalised; ArduPilot: GUID_OPTIONS bit 3 "real thrust").
4. SET_MESSAGE_INTERVAL LOCAL_POSITION_NED at the configured rate (COMMAND_ACK checked).
5. GPS_GLOBAL_ORIGIN (or HOME_POSITION) -> the vehicle origin's offset in the world ENU frame,
   unless an offset is configured.
Waiting for the first LOCAL_POSITION_NED is the link's part.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable
from dataclasses import dataclass

from pymavlink.dialects.v20 import common as mavlink

from mavformation.adapters.mavlink.config import MavlinkLinkConfig
from mavformation.adapters.mavlink.session import AutopilotKind, LinkError, Session
from mavformation.adapters.mavlink.view import (
    MSG_AUTOPILOT_VERSION,
    MSG_GPS_GLOBAL_ORIGIN,
    MSG_HEARTBEAT,
    MSG_HOME_POSITION,
    MSG_LOCAL_POSITION_NED,
    result_name,
)
from mavformation.core.frames import max_thrust_from_hover
from mavlink_common.geo import GeoPoint, LatLonAlt, enu_from_geodetic, geodetic_from_enu

log = logging.getLogger(__name__)

GUID_OPTIONS_REAL_THRUST = 8  # ArduCopter GUID_OPTIONS bit 3: SET_ATTITUDE_TARGET thrust is thrust
SIM_THR_PX4, SIM_THR_REAL = 0, 2  # sim-vehicles SIM_THR_SEMANTIC values
_SIM_PARAMS = ("SIM_LOCKSTEP", "SIM_STEP_MS", "SIM_THR_SEMANTIC")
SIM_UID_TAG = 0x53494D  # "SIM": sim-vehicles' AUTOPILOT_VERSION.uid >> 40
# How long an autopilot kind may take to publish its origin after boot: PX4 SITL's EKF has one
# within seconds; ArduPilot's needs GPS lock and EKF convergence (~20 s in SITL, more on a
# loaded machine or outdoors).
ORIGIN_TIMEOUT_S = {AutopilotKind.PX4: 15.0, AutopilotKind.ARDUPILOT: 90.0}
ORIGIN_PROGRESS_S = 5.0


@dataclass(frozen=True)
class VehicleInfo:
    """What the handshake learnt. Frames: ``origin_offset_enu_m`` is the vehicle's local-frame
    origin in the swarm's world ENU frame [m]."""

    sysid: int
    compid: int
    kind: AutopilotKind
    heartbeat_autopilot: int  # HEARTBEAT.autopilot as reported (MAV_AUTOPILOT_*)
    hover_thrust_norm: float  # normalised thrust that hovers the vehicle, (0, 1)
    hover_source: str  # "MPC_THR_HOVER", "MOT_THST_HOVER" or "config"
    max_thrust_n: float  # thrust of SET_ATTITUDE_TARGET.thrust = 1 [N]
    thrust_semantic: str  # what the vehicle now takes SET_ATTITUDE_TARGET.thrust to mean
    origin: GeoPoint | None  # the vehicle's local origin (None with a configured offset)
    origin_source: str  # "GPS_GLOBAL_ORIGIN", "HOME_POSITION" or "config"
    origin_offset_enu_m: tuple[float, float, float]
    param_bytewise: bool  # integer parameters bytewise (PX4) or C-cast (ArduPilot)
    simulator: bool  # sim-vehicles (AUTOPILOT_VERSION uid tag): its SIM_* parameters were read
    lockstep: bool  # the vehicle advances only on answering setpoints (sim-vehicles)
    step_ms: int | None  # its control step in lockstep [ms]
    lpos_interval_result: str  # MAV_RESULT of SET_MESSAGE_INTERVAL(LOCAL_POSITION_NED)


def _kind(choice: str, heartbeat_autopilot: int) -> AutopilotKind:
    if choice != "auto":
        return AutopilotKind(choice)
    if heartbeat_autopilot == mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA:
        return AutopilotKind.ARDUPILOT
    if heartbeat_autopilot != mavlink.MAV_AUTOPILOT_PX4:
        log.warning(
            "vehicle reports autopilot %d (neither PX4 nor ArduPilot): speaking PX4-style "
            "(set autopilot='ardupilot' to override)",
            heartbeat_autopilot,
        )
    return AutopilotKind.PX4


def _bytewise(capabilities: int | None, kind: AutopilotKind) -> bool:
    if capabilities is not None:
        if capabilities & mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE:
            return True
        if capabilities & mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_C_CAST:
            return False
    return kind is AutopilotKind.PX4


def _thrust_semantic(s: Session, kind: AutopilotKind, p: dict[str, float], t_s: float) -> str:
    """Make SET_ATTITUDE_TARGET.thrust mean what the link sends; returns a description."""
    sim = p.get("SIM_THR_SEMANTIC")
    if kind is AutopilotKind.PX4:
        if sim is not None and sim != SIM_THR_PX4:
            s.set_param("SIM_THR_SEMANTIC", SIM_THR_PX4, t_s)
        return "normalized (PX4)"
    if "GUID_OPTIONS" in p:
        opts = int(p["GUID_OPTIONS"])
        if not opts & GUID_OPTIONS_REAL_THRUST:
            s.set_param("GUID_OPTIONS", opts | GUID_OPTIONS_REAL_THRUST, t_s)
        return "real thrust (GUID_OPTIONS bit 3)"
    if sim is not None:
        if sim != SIM_THR_REAL:
            s.set_param("SIM_THR_SEMANTIC", SIM_THR_REAL, t_s)
        return "real thrust (SIM_THR_SEMANTIC 2, sim-vehicles' ArduPilot emulation)"
    raise LinkError(
        "ArduPilot path: the vehicle has no GUID_OPTIONS parameter, so SET_ATTITUDE_TARGET.thrust "
        "cannot be made to mean thrust (the default is a climb-rate request)"
    )


def _origin(
    s: Session,
    cfg: MavlinkLinkConfig,
    kind: AutopilotKind,
    clock: Callable[[], float],
    left: Callable[[], float],
) -> tuple[GeoPoint | None, str, tuple[float, float, float]]:
    if cfg.origin_offset_enu_m is not None:
        return None, "config", cfg.origin_offset_enu_m
    v = s.view
    timeout_s = cfg.origin_timeout_s if cfg.origin_timeout_s is not None else ORIGIN_TIMEOUT_S[kind]
    t0 = clock()
    t_end = t0 + min(timeout_s, left())
    while v.gps_origin is None and clock() < t_end:  # asked again each slice: SITL may be booting
        s.request_message(MSG_GPS_GLOBAL_ORIGIN)
        s.request_message(MSG_HOME_POSITION)
        if s.wait(lambda: v.gps_origin is not None, min(ORIGIN_PROGRESS_S, t_end - clock())):
            break
        if clock() < t_end:
            log.info(
                "vehicle %s: waiting for its origin (GPS_GLOBAL_ORIGIN: EKF origin), %.0f of "
                "%.0f s%s", v.sysid, clock() - t0, timeout_s, v.last_words(),
            )  # fmt: skip
    with s.lock:
        origin, home = v.gps_origin, v.home
    if origin is not None:
        source = "GPS_GLOBAL_ORIGIN"
    elif home is not None:  # origin = home global position minus home's local position
        geo, (n, e, d) = home
        origin = geodetic_from_enu(geo, -e, -n, d)
        source = "HOME_POSITION"
        log.warning("vehicle %s sent no GPS_GLOBAL_ORIGIN: origin from HOME_POSITION", v.sysid)
    else:
        raise LinkError(
            f"vehicle {v.sysid} sent neither GPS_GLOBAL_ORIGIN nor HOME_POSITION within "
            f"{timeout_s:g} s (its EKF has no origin yet: GPS fix?); wait longer "
            "(origin_timeout_s) or give the origin's world offset (origin_offset_enu_m)"
        )
    if cfg.world_ref is None:  # world_from_vehicle: mapped once the world is known (set_world)
        return origin, source, (0.0, 0.0, 0.0)
    return origin, source, checked_offset(v.sysid, cfg, origin, cfg.world_ref)


def checked_offset(
    sysid: int | None, cfg: MavlinkLinkConfig, origin: GeoPoint, ref: LatLonAlt
) -> tuple[float, float, float]:
    """The origin's offset in the world ``ref``, refused beyond max_origin_distance_m."""
    offset = offset_from_origin(ref, origin)
    check_origin_distance(sysid, cfg, origin, offset, ref)
    return offset


def check_origin_distance(
    sysid: int | None,
    cfg: MavlinkLinkConfig,
    origin: GeoPoint,
    offset: tuple[float, float, float],
    ref: LatLonAlt,
) -> None:
    """Refuse a vehicle whose origin is farther than max_origin_distance_m from the world
    reference: a wrong [world] or home would be flown as a huge position error."""
    dist_m = math.hypot(*offset)
    if dist_m > cfg.max_origin_distance_m:
        where = f"{dist_m / 1000:.1f} km" if dist_m >= 10_000 else f"{dist_m:.0f} m"
        raise LinkError(
            f"vehicle {sysid}: its origin ({origin.lat_deg:.6f}, {origin.lon_deg:.6f}, "
            f"{origin.alt_m:.1f} m) is {where} from the world reference "
            f"({ref.lat_deg:.6f}, {ref.lon_deg:.6f}, {ref.alt_m:.1f} m), more than "
            f"max_origin_distance_m = {cfg.max_origin_distance_m:g} m: refusing to fly it. "
            'Set the scenario\'s [world] to where the vehicles are, or world = "from_vehicle" '
            "(or their home to the world)"
        )


def run_handshake(
    s: Session, cfg: MavlinkLinkConfig, clock: Callable[[], float], timeout_s: float
) -> VehicleInfo:
    """Steps 1-5 of the module docstring; raises LinkError naming the step that failed."""
    t_end = clock() + timeout_s

    def left() -> float:
        return max(0.0, t_end - clock())

    v = s.view
    while not s.wait(lambda: v.heartbeats > 0, min(0.25, left())):
        if left() <= 0.0:
            who = "any vehicle" if cfg.vehicle_sysid is None else f"vehicle {cfg.vehicle_sysid}"
            raise LinkError(
                f"no HEARTBEAT from {who} on {cfg.describe_link()} within {timeout_s:g} s"
            )
        if v.frames > 0:  # the expected vehicle streams already: ask for its HEARTBEAT now
            s.request_message(MSG_HEARTBEAT)
    assert v.sysid is not None and v.autopilot is not None
    kind = _kind(cfg.autopilot, v.autopilot)
    # AUTOPILOT_VERSION's uid tells our simulator from a real autopilot (a scenario disturbance
    # is refused on the latter): asked again like a command, as a lossy link can drop either way.
    for _ in range(1 + cfg.command_retries):
        if v.capabilities is not None or left() <= 0.0:
            break
        s.request_message(MSG_AUTOPILOT_VERSION)
        s.wait(lambda: v.capabilities is not None, min(cfg.optional_param_timeout_s, left()))
    s.bytewise = _bytewise(v.capabilities, kind)

    hover_name = "MPC_THR_HOVER" if kind is AutopilotKind.PX4 else "MOT_THST_HOVER"
    required = [hover_name] if cfg.hover_thrust_norm is None else []
    # Only sim-vehicles has SIM_* parameters: asking a real autopilot prints errors on its
    # console and costs the optional-parameter timeout.
    simulator = v.uid is not None and v.uid >> 40 == SIM_UID_TAG
    optional = [
        *(_SIM_PARAMS if simulator else ()),
        *(["GUID_OPTIONS"] if kind is AutopilotKind.ARDUPILOT else []),
    ]
    p = s.read_params(
        required, optional, min(cfg.param_timeout_s, left()), cfg.optional_param_timeout_s
    )
    hover = cfg.hover_thrust_norm if cfg.hover_thrust_norm is not None else p[hover_name]
    try:
        max_thrust_n = max_thrust_from_hover(cfg.mass_kg, cfg.g_m_s2, hover)
    except ValueError as exc:
        raise LinkError(f"vehicle {v.sysid}: {hover_name} = {hover:g} is unusable: {exc}") from exc
    semantic = _thrust_semantic(s, kind, p, min(cfg.param_timeout_s, left()))
    lockstep = p.get("SIM_LOCKSTEP", 0.0) == 1.0
    step_ms = int(p.get("SIM_STEP_MS", 20)) if lockstep else None

    interval_us = 1e6 / cfg.lpos_rate_hz
    res = s.command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, [MSG_LOCAL_POSITION_NED, interval_us])
    if res != mavlink.MAV_RESULT_ACCEPTED:
        log.warning(
            "vehicle %d: SET_MESSAGE_INTERVAL(LOCAL_POSITION_NED, %.0f us) %s%s; using its "
            "default rate",
            v.sysid,
            interval_us,
            result_name(res),
            v.last_words(),
        )

    origin, source, offset = _origin(s, cfg, kind, clock, left)
    info = VehicleInfo(
        sysid=v.sysid,
        compid=v.compid,
        kind=kind,
        heartbeat_autopilot=v.autopilot,
        hover_thrust_norm=hover,
        hover_source="config" if cfg.hover_thrust_norm is not None else hover_name,
        max_thrust_n=max_thrust_n,
        thrust_semantic=semantic,
        origin=origin,
        origin_source=source,
        origin_offset_enu_m=offset,
        param_bytewise=s.bytewise,
        simulator=simulator,
        lockstep=lockstep,
        step_ms=step_ms,
        lpos_interval_result=result_name(res),
    )
    log.info("vehicle %d connected: %s", v.sysid, info)
    return info


def offset_from_origin(world_ref: LatLonAlt, origin: GeoPoint) -> tuple[float, float, float]:
    """World-ENU offset [m] of a (new) vehicle origin."""
    off = enu_from_geodetic(world_ref, origin)
    return float(off[0]), float(off[1]), float(off[2])
