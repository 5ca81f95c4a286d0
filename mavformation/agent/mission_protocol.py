"""The mission's vocabulary (mavformation/agent/mission.py): its configuration, the operations it
asks its driver to run, the events it takes and the actions it gives, and its exit statuses."""

from __future__ import annotations

import enum
import json
import math
from dataclasses import dataclass
from typing import Literal

import numpy as np

from mavformation.agent.control import StepReport
from mavformation.agent.ports import AttitudeThrustSetpoint, MissionBus
from mavformation.core.thrust import attitude_from_input

# Exit status: 0 done (or stopped); 1 the bus failed; 2 configuration; 3 vehicle not reached,
# refused or lost; 4 rule neighbours never appeared (or no agreed t = 0); 5 the vehicle left
# offboard by itself (its failsafe, or a pilot or GCS mode change: the agent stops commanding and
# does not re-engage or hand back).
EXIT_OK, EXIT_HOST, EXIT_CONFIG, EXIT_VEHICLE, EXIT_NEIGHBOURS, EXIT_LEFT_OFFBOARD = (
    0,
    1,
    2,
    3,
    4,
    5,
)
ALIVE_CHECK_S = 0.5  # without a new own state for this long, check the vehicle's heartbeat
REPUBLISH_S = 0.1  # lockstep: re-publish a parked step's state this often (a put made before a
#                    neighbour's subscription was routed is lost; a repeat is dropped as duplicate)
START_LEAD_S = 1.0  # real time: take offboard this long before t = 0 (~0.6 s of hover stream)
AT_START_M = 0.3  # ground start: "climbed to its start position" (ready for the clock)
RETRY_MARGIN_S = 1.0  # a connect retry needs at least this much of the timeout left


@dataclass(frozen=True)
class MissionConfig:
    vehicle_id: int
    rule_ids: tuple[int, ...]  # neighbours of this vehicle's enabled collision rules, sorted
    start_enu_m: tuple[float, float, float]
    duration_s: float  # the mission ends at this mission time
    ts_s: float  # control period (gaps in the vehicle's clock count missed steps)
    hover: AttitudeThrustSetpoint  # level, thrust m g: streamed before t = 0
    lockstep: bool = False
    ground_start: bool = False
    takeoff_alt_m: float = 0.0  # ground start: the climb's target above the vehicle's home
    # Vehicle time of the mission's t = 0 (expert override); None: agreed over the bus with
    # every agent of ``group_ids`` (mavformation/agent/mission_clock.py). Lockstep: always 0.
    mission_start_s: float | None = None
    # Real time on sim-vehicles: t = 0 given by the launcher once every agent is ready (a
    # StartGiven event; mavformation/launch/start.py), awaited at most clock_wait_s.
    start_from_launcher: bool = False
    group_ids: tuple[int, ...] = ()  # every vehicle of the scenario (the clock's group)
    # world = "from_vehicle" (mission_world.py): the vehicle the world is derived from (None:
    # the scenario's [world], ``world_lla``, which the clock votes carry), and the longest
    # wait for its world.
    world_from_vehicle: int | None = None
    world_wait_s: float = 30.0
    world_lla: tuple[float, float, float] | None = None
    clock_lead_s: float = 3.0  # the proposed t = 0 lies this far ahead
    clock_wait_s: float = 30.0  # longest wait for an agreed t = 0
    # Refused (not warned) farther than this from start_enu_m when the mission starts: well
    # above a hovering autopilot's position-hold error (~0.1 m), below the 1.45 m separation
    # of the paper's collision rules (fig 9b), so a misplaced vehicle cannot start inside a
    # neighbour's keep-out distance unnoticed.
    max_start_offset_m: float = 1.0
    climb_wait_s: float = 60.0  # ground start: longest climb to the start position
    # Real time: fly at the vehicle's own heading (read at engage), not the scenario's; the
    # shell sets it unless the scenario asks for a heading (controller.heading_enu_rad != 0).
    keep_heading: bool = False
    mass_kg: float = 1.0  # the hover and the kept heading's attitude (eqs 36-38)
    g_m_s2: float = 9.81
    neighbour_hint: str = ""
    # This vehicle's scenario disturbances, described; refused on a vehicle that cannot apply
    # them (a real autopilot: the agent does not set SIH_WIND_* / SIM_WIND_*) unless ignored.
    disturbances: tuple[str, ...] = ()
    ignore_disturbances: bool = (
        False  # why neighbours may not be found, and what to pass (the shell's)
    )
    end_action: Literal["hold", "land"] = "hold"
    step_timeout_s: float = 2.0  # lockstep: longest wait for the rule neighbours' step states
    neighbour_wait_s: float = 30.0  # longest wait for the rule neighbours to appear
    connect_timeout_s: float = 20.0
    retry_connect: bool = False  # retry a failed handshake within connect_timeout_s (hosts)
    status_period_s: float = 1.0  # status lines, on the mission clock

    def __post_init__(self) -> None:
        if self.vehicle_id in self.rule_ids:
            raise ValueError(f"vehicle {self.vehicle_id}: a collision rule against itself")
        for name in ("duration_s", "ts_s", "step_timeout_s", "connect_timeout_s"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0.0):
                raise ValueError(f"{name}: must be finite and > 0 s, got {v!r}")
        if not (math.isfinite(self.neighbour_wait_s) and self.neighbour_wait_s >= 0.0):
            raise ValueError(
                f"neighbour_wait_s: must be finite and >= 0 s, got {self.neighbour_wait_s!r}"
            )
        if not (math.isfinite(self.max_start_offset_m) and self.max_start_offset_m > 0.0):
            raise ValueError(f"max_start_offset_m: must be > 0 m, got {self.max_start_offset_m!r}")
        if self.mission_start_s is not None and not math.isfinite(self.mission_start_s):
            raise ValueError(f"mission_start_s: must be finite, got {self.mission_start_s!r}")
        if self.start_from_launcher and (self.mission_start_s is not None or self.lockstep):
            raise ValueError("start_from_launcher: not with mission_start_s or lockstep")
        if not (math.isfinite(self.world_wait_s) and self.world_wait_s > 0.0):
            raise ValueError(f"world_wait_s: must be finite and > 0 s, got {self.world_wait_s!r}")
        if self.world_from_vehicle is not None and self.world_from_vehicle not in self.group_ids:
            raise ValueError(
                f"world_from_vehicle: vehicle {self.world_from_vehicle} is not in {self.group_ids}"
            )
        if self.end_action not in ("hold", "land"):
            raise ValueError(f"end_action: 'hold' or 'land', got {self.end_action!r}")


def yaw_enu_rad(q_enu_flu: np.ndarray) -> float:
    """Heading of body x (FLU) in the ENU world frame, from (w, x, y, z)."""
    w, x, y, z = (float(c) for c in q_enu_flu)
    return math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))


def with_heading(
    sp: AttitudeThrustSetpoint, u_enu_m_s2: np.ndarray, cfg: MissionConfig, heading_enu_rad: float
) -> AttitudeThrustSetpoint:
    """The same thrust vector (eqs 36-37) at another heading (eq 38)."""
    att = attitude_from_input(u_enu_m_s2, cfg.mass_kg, cfg.g_m_s2, heading_enu_rad)
    return AttitudeThrustSetpoint(sp.t_s, att.thrust_n, att.q_enu_flu, sp.answers_seq)


def hover_setpoint(mass_kg: float, g_m_s2: float, heading_enu_rad: float) -> AttitudeThrustSetpoint:
    """Level at thrust m g, answering no state (eqs 36-38 at u = 0)."""
    att = attitude_from_input(np.zeros(3), mass_kg, g_m_s2, heading_enu_rad)
    return AttitudeThrustSetpoint(0.0, att.thrust_n, att.q_enu_flu, -1)


class Op(enum.Enum):
    """What the mission asks its driver to run off the flight loop."""

    CONNECT = "connect"  # link.connect(arg: timeout_s)
    OPEN_BUS = "open_bus"  # the bus factory -> BusOpened
    TAKEOFF = "takeoff"  # link.takeoff(arg: alt_m above home)
    SYNC_CLOCK = "sync_clock"  # link.sync_clock(arg: timeout_s) -> ClockSync
    ENGAGE = "engage"  # link.start_offboard(arg: hover); link.arm(arg)
    HAND_BACK = "hand_back"  # link.hold() or link.land() (arg: "hold" | "land")


# --- events (driver -> mission) --------------------------------------------------------------


@dataclass(frozen=True)
class OpDone:
    op: Op
    error: str | None = None  # None: it worked; else why not (the port's exception text)
    result: object = None  # what the operation returned (SYNC_CLOCK: a ClockSync)


@dataclass(frozen=True)
class BusOpened:
    bus: MissionBus


@dataclass(frozen=True)
class StartGiven:
    """The launcher's t = 0 on the vehicle's clock (start_from_launcher)."""

    mission_start_s: float


@dataclass(frozen=True)
class Stop:
    """SIGINT/SIGTERM, or the launcher is gone: hand back and exit 0."""


Event = OpDone | BusOpened | StartGiven | Stop


# --- actions (mission -> driver) -------------------------------------------------------------


@dataclass(frozen=True)
class Run:
    op: Op
    arg: float | str | AttitudeThrustSetpoint | None = None


@dataclass(frozen=True)
class Say:
    line: str
    stream: Literal["out", "err"] = "out"


@dataclass(frozen=True)
class OpenTelemetry:
    """Start this agent's telemetry file (once the rule neighbours are present)."""


@dataclass(frozen=True)
class Record:
    report: StepReport
    leg_index: int = 0  # the agent's formation leg after this step (agent/legs_notice.py)


@dataclass(frozen=True)
class CloseTelemetry:
    pass


@dataclass(frozen=True)
class Close:
    """Close the link and the bus (after the hand-back)."""


Action = Run | Say | OpenTelemetry | Record | CloseTelemetry | Close


@dataclass(frozen=True)
class Poll:
    actions: tuple[Action, ...]
    exit_code: int | None  # set once: the mission is over, every action above done last
    wake_at_s: float  # poll again by then even without an event


class Phase(enum.Enum):
    CONNECTING = "connecting"
    OPENING_BUS = "opening_bus"
    WAITING_WORLD = "waiting_world"  # world = "from_vehicle": the reference's world (mission_world)
    WAITING_NEIGHBOURS = "waiting_neighbours"
    TAKING_OFF = "taking_off"
    AGREEING = "agreeing"  # t = 0 over the bus (mission_clock.py)
    SYNCING = "syncing"  # the vehicle's clock against the wall clock
    WAITING_START = "waiting_start"
    ENGAGING = "engaging"
    FLYING = "flying"
    HANDING_BACK = "handing_back"
    DONE = "done"


class MissionClock:
    """The bus's clock for staleness: the last own state's mission time (ports.Clock)."""

    def __init__(self) -> None:
        self.t_s = 0.0

    def now_s(self) -> float:
        return self.t_s


def status_line(vid: int, rep: StepReport, mode: str, extra: dict[str, object]) -> str:
    err = float(np.linalg.norm(rep.pos_enu_m - rep.ref_enu_m))
    return json.dumps(
        {
            "vehicle": vid,
            "t_s": round(rep.t_s, 3),
            "mode": mode,
            "pos_err_m": round(err, 4),
            "qp_us": round(rep.solve_time_us, 1),
            "qp_status": rep.status.value,
            "pos_enu_m": [round(float(v), 4) for v in rep.pos_enu_m],
            **extra,
        }
    )
