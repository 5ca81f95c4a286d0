"""The agent's ports (VehicleLink, NeighbourBus, Clock) and the states they carry.

Everything here is in the swarm's shared ENU world frame (x East, y North, z Up), SI units.
Conversion to MAVLink's NED/FRD happens only in ``adapters/mavlink_link.py``.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Protocol

import numpy as np
from numpy.typing import NDArray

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
