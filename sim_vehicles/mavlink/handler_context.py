"""What the MAVLink handlers (commands.py, params_protocol.py) may use of a vehicle.

``sim_vehicles.vehicle.SimVehicle`` satisfies it; the handlers are typed against this narrow
protocol, not the class, so they import nothing of the vehicle (no import cycle) and what they
reach is written down here.
"""

from __future__ import annotations

from typing import Protocol

from mavlink_common.geo import GeoPoint
from sim_vehicles.autopilot.param_table import ParamTable
from sim_vehicles.autopilot.state_machine import Autopilot, Kinematics
from sim_vehicles.mavlink.endpoint import Counters, MavLink
from sim_vehicles.mavlink.telemetry import StreamSchedule


class VehicleContext(Protocol):
    """One vehicle as its handlers see it (times in vehicle time, positions local NED)."""

    table: ParamTable
    autopilot: Autopilot
    kin: Kinematics  # the current step's state, as the autopilot's estimator knows it
    origin: GeoPoint  # the local frame's origin (GPS_GLOBAL_ORIGIN)
    links: tuple[MavLink, MavLink]  # api, gcs
    schedules: dict[str, StreamSchedule]  # per link name: message streams and intervals
    counters: Counters
    heartbeat_interval_s: float
    dist_until_s: float  # the test disturbance (MAV_CMD_USER_1) acts until this vehicle time
    ardupilot_hold_number: int  # ArduCopter: the hold mode asked for (LOITER 5 or BRAKE 17)

    @property
    def sysid(self) -> int: ...

    @property
    def t_s(self) -> float: ...

    @property
    def time_boot_ms(self) -> int: ...

    @property
    def step_s(self) -> float: ...

    @property
    def ardupilot(self) -> bool: ...

    def send_stream(self, link: MavLink, msg_id: int) -> None: ...

    def send_heartbeat(self, link: MavLink) -> None: ...

    def statustext(
        self, severity: int, text: str, link: MavLink | None = None, kind: str = ""
    ) -> None: ...

    def reject(self, link: MavLink, kind: str, text: str, severity: int = 4) -> None: ...

    def flush_autopilot_messages(self) -> None: ...
