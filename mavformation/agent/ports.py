"""The agent's ports and the states they carry.

``VehicleLink`` and ``NeighbourBus`` are what the control law needs (states in, setpoints out);
``MissionLink`` and ``MissionBus`` widen them to what the mission needs
(mavformation/agent/mission.py: connect, offboard, arm, takeoff, hand-back, liveliness). In-memory
fakes of every port live beside them in ``mavformation/agent/fakes.py``.

Everything here is in the swarm's shared ENU world frame (x East, y North, z Up), SI units.
Conversion to MAVLink's NED/FRD happens only in ``adapters/mavlink_link.py``.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from typing import TYPE_CHECKING, Protocol

import numpy as np
from numpy.typing import NDArray

if TYPE_CHECKING:
    from mavformation.agent.mission_clock import ClockSync, ClockVote
    from mavformation.agent.mission_world import WorldVote
    from mavlink_common.geo import LatLonAlt

Vec3 = NDArray[np.float64]


@dataclass(frozen=True)
class OwnState:
    """The agent's own vehicle, as measured (LOCAL_POSITION_NED mapped into the world ENU frame)."""

    t_s: float  # time of the measurement on the swarm clock
    pos_enu_m: Vec3
    vel_enu_m_s: Vec3
    seq: int  # rises by one per published state (lockstep step index in lockstep mode)


@dataclass(frozen=True)
class NeighbourState:
    """A neighbour's state as received over the bus (see docs/zenoh.md for the payload)."""

    vehicle_id: int
    t_s: float  # time on the swarm clock when the sender measured it
    pos_enu_m: Vec3
    vel_enu_m_s: Vec3
    seq: int
    # The sender's formation leg (core/leg_reference.py): index and latched settled flag
    # (payload v2; a v1 payload reads as leg 0, not settled).
    leg_index: int = 0
    leg_settled: bool = False
    # The sender's shared plan (payload v3, ``neighbour_prediction = "shared_plan"``): its
    # predicted positions (P, 3) at t_s + j plan_dt_s, j = 1..P; None when not shared.
    plan_enu_m: NDArray[np.float64] | None = None
    plan_dt_s: float = 0.0

    @classmethod
    def of(
        cls,
        vehicle_id: int,
        own: OwnState,
        leg: tuple[int, bool] = (0, False),
        plan: tuple[float, NDArray[np.float64]] | None = None,
    ) -> NeighbourState:
        """What vehicle ``vehicle_id`` publishes of its own state (the one place it is built);
        ``leg``: its (leg index, settled) from FormationAgent.leg_status(); ``plan``:
        (plan_dt_s, plan_enu_m) from FormationAgent.shared_plan()."""
        dt, pts = (0.0, None) if plan is None else plan
        return cls(
            vehicle_id, own.t_s, own.pos_enu_m, own.vel_enu_m_s, own.seq, leg[0], leg[1], pts, dt
        )


@dataclass(frozen=True)
class AttitudeThrustSetpoint:
    """What the agent sends its vehicle each control step (eqs 36-38), before MAVLink conversion."""

    t_s: float
    thrust_n: float  # |f| of eq (37)
    q_enu_flu: NDArray[np.float64]  # (w, x, y, z): body FLU -> world ENU rotation
    answers_seq: int  # OwnState.seq this setpoint was computed from (lockstep)


class Clock(Protocol):
    def now_s(self) -> float:
        """Seconds on the swarm clock (simulated offline/lockstep, monotonic wall clock live)."""
        ...


class VehicleLink(Protocol):
    """The agent's own vehicle."""

    def latest_state(self) -> OwnState | None:
        """The newest state not yet returned, or None when nothing new arrived."""
        ...

    def send_setpoint(self, sp: AttitudeThrustSetpoint) -> None: ...


class NeighbourBus(Protocol):
    """Neighbour states in, own state out."""

    def publish(self, state: NeighbourState) -> None: ...

    def neighbours(self) -> Mapping[int, NeighbourState]:
        """The newest valid state of every neighbour heard from (own id excluded)."""
        ...

    def close(self) -> None: ...


class VehicleLinkError(RuntimeError):
    """The vehicle could not be reached or refused a step (the adapter's LinkError is one)."""


class NeighbourBusError(RuntimeError):
    """The bus could not open or publish (the adapter's BusError is one)."""


class MissionLink(VehicleLink, Protocol):
    """The vehicle as the mission drives it. The blocking calls (``connect``, ``takeoff``,
    ``start_offboard``, ``arm``, ``hold``, ``land``) raise VehicleLinkError saying why; the
    mission's driver runs them off the flight loop. The others never block and never raise."""

    def connect(self, timeout_s: float) -> object:
        """Handshake; what was learnt (logged)."""
        ...

    def takeoff(self, alt_m: float) -> None:
        """Arm and climb ``alt_m`` above the vehicle's home with its own controller; returns
        once accepted."""
        ...

    def sync_clock(self, timeout_s: float) -> ClockSync:
        """The vehicle's boot clock against the wall clock (Unix time), measured now."""
        ...

    def set_world(self, world: LatLonAlt) -> None:
        """``world = "from_vehicle"``: map the vehicle's states into this world from now on
        (before it, a link connected without a world returns no state). Raises
        VehicleLinkError when the vehicle's origin is too far from it (never blocks)."""
        ...

    def start_offboard(self, hover: AttitudeThrustSetpoint) -> None:
        """Stream ``hover`` and switch to the mode the agent flies in (PX4 OFFBOARD)."""
        ...

    def arm(self, stream: AttitudeThrustSetpoint | None = None) -> None: ...

    def hold(self) -> None:
        """Hand back: hold position in the vehicle's own mode."""
        ...

    def land(self) -> None: ...

    def vehicle_alive(self) -> bool:
        """A vehicle heartbeat arrived recently."""
        ...

    def in_offboard(self) -> bool | None:
        """Whether the vehicle is in the mode the agent flies in (None: not known yet)."""
        ...

    def mode_name(self) -> str:
        """The vehicle's current mode, for messages."""
        ...

    def attitude_q_enu_flu(self) -> NDArray[np.float64] | None:
        """The vehicle's attitude (w, x, y, z), body FLU -> world ENU, if it is streamed."""
        ...

    def latency_stats(self) -> dict[str, float]:
        """State arrival -> answering setpoint sent [ms]: n, p50_ms, p99_ms, max_ms."""
        ...

    def notify(self, text: str) -> None:
        """A short text for the vehicle's GCS (STATUSTEXT: agent/legs_notice.py)."""
        ...

    def close(self) -> None: ...


class MissionBus(NeighbourBus, Protocol):
    """The bus as the mission uses it: lockstep's same-step lookups and liveliness."""

    def neighbours_at(self, seq: int) -> Mapping[int, NeighbourState]:
        """Every neighbour's state of step ``seq``, else its newest older one, else its newest."""
        ...

    def has_step(self, seq: int, ids: Iterable[int]) -> bool:
        """Every listed neighbour's latest state has seq >= ``seq`` (never blocks)."""
        ...

    def present_ids(self) -> set[int]:
        """Neighbours whose liveliness token is alive."""
        ...

    def counters(self) -> dict[str, int]:
        """Received samples by outcome (for the ``bus`` line)."""
        ...

    def put_clock_vote(self, vote: ClockVote) -> None:
        """Publish this agent's vote on the mission start (mission_clock.py)."""
        ...

    def clock_votes(self) -> Mapping[int, ClockVote]:
        """The other agents' latest votes on the mission start."""
        ...

    def put_world_vote(self, vote: WorldVote) -> None:
        """Publish this agent's vote on the derived world (mission_world.py)."""
        ...

    def world_votes(self) -> Mapping[int, WorldVote]:
        """The other agents' latest votes on the derived world."""
        ...


class SimClock:
    """A clock advanced by hand (offline runner, lockstep, tests)."""

    def __init__(self, t0_s: float = 0.0) -> None:
        self._t_s = t0_s

    def now_s(self) -> float:
        return self._t_s

    def advance(self, dt_s: float) -> None:
        self._t_s += dt_s


class InMemoryBus:
    """A shared dict standing for the network: every handle sees every other's latest state."""

    def __init__(self, own_id: int, medium: dict[int, NeighbourState]) -> None:
        self._own_id = own_id
        self._medium = medium

    def publish(self, state: NeighbourState) -> None:
        self._medium[state.vehicle_id] = state

    def neighbours(self) -> Mapping[int, NeighbourState]:
        return {k: v for k, v in self._medium.items() if k != self._own_id}

    def close(self) -> None:
        pass
