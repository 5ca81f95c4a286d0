"""Start-up configuration of one simulated vehicle (``sim_vehicles.vehicle.SimVehicle``)."""

from __future__ import annotations

from dataclasses import dataclass, field

from mavlink_common.geo import GeoPoint
from sim_vehicles.mavlink.endpoint import Address
from sim_vehicles.physics.disturbance import Disturbance
from sim_vehicles.physics.params import VehicleParams
from sim_vehicles.physics.profiles import DEFAULT_PROFILE

MAV_AUTOPILOT_GENERIC = 0
MAV_AUTOPILOT_PX4 = 12
MAV_AUTOPILOT_ARDUPILOTMEGA = 3


@dataclass(frozen=True)
class VehicleConfig:
    """Start-up configuration of one vehicle (positions in metres, NED)."""

    sysid: int
    start_world_ned_m: tuple[float, float, float]
    world_ref: GeoPoint
    api_local: Address
    api_remote: Address
    gcs_local: Address
    gcs_remote: Address
    compid: int = 1
    yaw_rad: float = 0.0
    in_air: bool = False
    common_origin: bool = False
    lockstep: bool = False
    step_s: float = 0.02
    lockstep_timeout_s: float = 1.0
    autopilot_type: int = MAV_AUTOPILOT_PX4
    tlog_dir: str | None = None
    disturbances: tuple[Disturbance, ...] = ()
    """Scheduled plant-input forces; their times are mission times (see ``mission_start_s``)."""
    mission_start_s: float = 0.0
    """Reported time [s] (time_boot_ms) of mission time 0: a disturbance acts when active at
    t - this."""
    params: VehicleParams | None = None
    """Plant parameters (None: the profile's airframe); the ``vparams`` argument of SimVehicle
    wins."""
    profile: str = DEFAULT_PROFILE
    """Inner loop and airframe (sim_vehicles/physics/profiles.py: ideal, px4, arducopter)."""
    signing_key: bytes | None = field(default=None, repr=False)
    """MAVLink 2 signing key (32 bytes; None: no signing). See mavlink_common/signing.py."""
    api_url: str | None = None
    """The API link as a connection URL (tcpin://, serial://); None: UDP api_local -> api_remote."""
    boot_age_s: float = 0.0
    """The reported clock (time_boot_ms, TIMESYNC) is that of a vehicle booted this long before
    step 0 [s]: a vehicle booted long ago, without waiting (docs/mission_clock.md)."""
