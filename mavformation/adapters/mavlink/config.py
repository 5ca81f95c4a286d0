"""Configuration of the agent's MAVLink link (frozen, validated; see docs/agent_mavlink.md)."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Literal

from pymavlink.dialects.v20 import common as mavlink

from mavlink_common.geo import GeoPoint, LatLonAlt
from mavlink_common.url import parse_mavlink_url

PX4_API_PORT_BASE = 14540


@dataclass(frozen=True)
class MavlinkLinkConfig:
    """One agent's link to its vehicle. Exactly one of ``world_ref``/``origin_offset_enu_m``.

    mass_kg, g_m_s2: the controller's vehicle model (thrust scale = m g / hover thrust) [kg, m/s^2].
    world_ref: the swarm's world ENU origin (lat/lon [deg], alt AMSL [m]); the vehicle's origin
        comes from its GPS_GLOBAL_ORIGIN. origin_offset_enu_m: or the vehicle origin's world ENU
        position given directly [m]. world_from_vehicle: or neither: the world comes later
        (``set_world``: world = "from_vehicle", mavformation/agent/mission_world.py).
    listen_host/listen_port: our UDP socket. remote: where to send before the vehicle has spoken
        (None: wait for it, as with PX4, which sends to 14540+i).
    url: or the link as a connection URL (udpin://, udpout://, tcp://, serial://;
        docs/connections.md), which replaces listen_host/listen_port/remote.
    own_sysid/own_compid: our MAVLink identity (onboard computer). vehicle_sysid: the expected
        vehicle (None: the first autopilot HEARTBEAT); others are counted and ignored.
    autopilot: "auto" (from HEARTBEAT.autopilot; ArduPilot if ARDUPILOTMEGA, else PX4-style),
        "px4" or "ardupilot". hover_thrust_norm: override of the vehicle's hover parameter (0, 1).
    lpos_rate_hz: LOCAL_POSITION_NED rate asked for. Timeouts in seconds (wall clock).
    origin_timeout_s: how long to wait for the vehicle's origin (its EKF's GPS_GLOBAL_ORIGIN);
        None: ORIGIN_TIMEOUT_S of its autopilot kind (ArduPilot needs ~20-45 s after boot).
    max_origin_distance_m: a vehicle whose origin is farther than this from world_ref is refused
        before anything is commanded (a wrong [world] or home would otherwise be flown) [m].
    signing_key: MAVLink 2 signing key (32 bytes; ``mavlink_common.signing_keys.load_key``) or
        None: with a key every frame sent is signed and unsigned vehicle frames are dropped.
    """

    mass_kg: float
    world_ref: LatLonAlt | None = None
    origin_offset_enu_m: tuple[float, float, float] | None = None
    world_from_vehicle: bool = False
    listen_host: str = "127.0.0.1"
    listen_port: int = PX4_API_PORT_BASE
    remote: tuple[str, int] | None = None
    own_sysid: int = 245
    own_compid: int = mavlink.MAV_COMP_ID_ONBOARD_COMPUTER
    vehicle_sysid: int | None = None
    vehicle_compid: int = mavlink.MAV_COMP_ID_AUTOPILOT1
    autopilot: Literal["auto", "px4", "ardupilot"] = "auto"
    hover_thrust_norm: float | None = None
    # ArduPilot without hover_thrust_norm: the hover thrust learned in flight (adapters/mavlink/
    # hover.py) is checked against MOT_THST_HOVER ("measure") or also flown ("fly").
    learn_hover: Literal["measure", "fly"] = "measure"
    g_m_s2: float = 9.81
    lpos_rate_hz: float = 50.0
    heartbeat_period_s: float = 1.0
    heartbeat_timeout_s: float = 3.0
    command_timeout_s: float = 1.0
    command_retries: int = 2
    param_timeout_s: float = 3.0
    optional_param_timeout_s: float = 0.6
    origin_timeout_s: float | None = None  # None: as long as the autopilot kind needs (below)
    max_origin_distance_m: float = 1000.0
    mode_timeout_s: float = 3.0
    arm_not_ready_s: float = 30.0  # how long a vehicle whose preflight checks fail is re-asked
    ardupilot_guided_mode: int = 20  # GUIDED_NOGPS
    # BRAKE: holds position with no RC input (LOITER reads the throttle stick: at SITL's
    # minimum it descends to the ground); LAND is accepted from it.
    ardupilot_hold_mode: int = 17
    ardupilot_takeoff_mode: int = 4  # GUIDED: ArduCopter's NAV_TAKEOFF needs it
    ardupilot_land_mode: int = 9  # LAND
    signing_key: bytes | None = field(default=None, repr=False)
    url: str | None = None

    def __post_init__(self) -> None:
        def need(ok: bool, name: str, rule: str) -> None:
            if not ok:
                raise ValueError(f"{name}: must be {rule}, got {getattr(self, name)!r}")

        need(math.isfinite(self.mass_kg) and self.mass_kg > 0, "mass_kg", "> 0 kg")
        need(math.isfinite(self.g_m_s2) and self.g_m_s2 > 0, "g_m_s2", "> 0 m/s^2")
        given = (self.world_ref is not None) + (self.origin_offset_enu_m is not None)
        if given + self.world_from_vehicle != 1:
            raise ValueError(
                "give exactly one of world_ref, origin_offset_enu_m and world_from_vehicle"
            )
        if self.world_ref is not None:  # validated, and a plain GeoPoint from any lat/lon/alt
            ref = self.world_ref
            object.__setattr__(self, "world_ref", GeoPoint(ref.lat_deg, ref.lon_deg, ref.alt_m))
        if self.origin_offset_enu_m is not None:
            off = tuple(float(c) for c in self.origin_offset_enu_m)
            need(
                len(off) == 3 and all(map(math.isfinite, off)), "origin_offset_enu_m", "3 finite m"
            )
            object.__setattr__(self, "origin_offset_enu_m", off)
        need(0 < self.listen_port < 65536, "listen_port", "in 1..65535")
        for name in ("own_sysid", "vehicle_sysid"):
            v = getattr(self, name)
            need(v is None or 1 <= v <= 255, name, "in 1..255")
        need(self.vehicle_sysid != self.own_sysid, "vehicle_sysid", "different from own_sysid")
        need(0 <= self.own_compid <= 255, "own_compid", "in 0..255")
        need(1 <= self.vehicle_compid <= 255, "vehicle_compid", "in 1..255")
        need(self.autopilot in ("auto", "px4", "ardupilot"), "autopilot", "auto|px4|ardupilot")
        h = self.hover_thrust_norm
        need(h is None or 0.0 < h < 1.0, "hover_thrust_norm", "in (0, 1)")
        need(0 < self.lpos_rate_hz <= 1000, "lpos_rate_hz", "in (0, 1000] Hz")
        for name in (
            "heartbeat_period_s",
            "heartbeat_timeout_s",
            "command_timeout_s",
            "param_timeout_s",
            "optional_param_timeout_s",
            "mode_timeout_s",
            "arm_not_ready_s",
        ):
            need(getattr(self, name) > 0, name, "> 0 s")
        t = self.origin_timeout_s
        need(t is None or (math.isfinite(t) and t > 0), "origin_timeout_s", "None or > 0 s")
        d = self.max_origin_distance_m
        need(math.isfinite(d) and d > 0, "max_origin_distance_m", "> 0 m")
        need(self.command_retries >= 0, "command_retries", ">= 0")
        need(self.learn_hover in ("measure", "fly"), "learn_hover", "'measure' or 'fly'")
        if self.url is not None:
            parse_mavlink_url(self.url)  # ValueError naming the URL and its rule
        k = self.signing_key
        if k is not None and (not isinstance(k, bytes) or len(k) != 32):
            raise ValueError("signing_key: must be 32 bytes or None")

    def describe_link(self) -> str:
        """The link for messages: its URL, or the UDP port it listens on."""
        return (
            self.url if self.url is not None else f"udpin://{self.listen_host}:{self.listen_port}"
        )

    @classmethod
    def for_instance(cls, i: int, **kw: Any) -> MavlinkLinkConfig:
        """Config listening on the PX4 API port of instance ``i`` (14540 + i)."""
        return cls(listen_port=PX4_API_PORT_BASE + i, **kw)
