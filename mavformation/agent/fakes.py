"""In-memory fakes of the mission's ports (ports.MissionLink, ports.MissionBus, ports.Clock).

For unit tests of the mission logic (tests/test_mission.py): no sockets, no threads, a simulated
clock. ``FakeVehicle`` is a perfect-tracking vehicle (as crazyswarm2's ``none`` backend): in
OFFBOARD it is the point mass the MPC models, accelerating exactly as its last setpoint's thrust
vector says (eqs 36-38 read backwards: a = R(q) f e3 / m - g e3, held over the period); in any
other mode it holds still. Every blocking call can be scripted to fail, and the vehicle can be
lost or taken over by a pilot at a given time. ``FakeWorld.wait`` advances the clock to the next
thing that happens (a vehicle's next state, a scheduled event), never past a pending state.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass, field
from types import SimpleNamespace

import numpy as np

from mavformation.agent.mission_clock import ClockSync, ClockVote
from mavformation.agent.mission_world import WorldVote
from mavformation.agent.ports import (
    AttitudeThrustSetpoint,
    NeighbourBusError,
    NeighbourState,
    OwnState,
    Vec3,
    VehicleLinkError,
)
from mavlink_common.geo import LatLonAlt, enu_from_geodetic


class FakeClock:
    """ports.Clock, advanced by hand (also the driver's clock: call it)."""

    def __init__(self, t0_s: float = 0.0) -> None:
        self.t_s = t0_s

    def now_s(self) -> float:
        return self.t_s

    def __call__(self) -> float:
        return self.t_s

    def advance_to(self, t_s: float) -> None:
        self.t_s = max(self.t_s, t_s)


def _thrust_accel_enu_m_s2(sp: AttitudeThrustSetpoint, mass_kg: float, g_m_s2: float) -> Vec3:
    """a = R(q_enu_flu) [0, 0, f] / m - g e3: the acceleration the setpoint commands."""
    w, x, y, z = (float(c) for c in sp.q_enu_flu)
    n = math.sqrt(w * w + x * x + y * y + z * z)
    w, x, y, z = w / n, x / n, y / n, z / n
    body_z = np.array([2 * (x * z + w * y), 2 * (y * z - w * x), 1 - 2 * (x * x + y * y)])
    accel: Vec3 = body_z * sp.thrust_n / mass_kg - np.array([0.0, 0.0, g_m_s2])
    return accel


@dataclass
class FakeVehicle:
    """ports.MissionLink in memory. Vehicle time is the clock's minus ``boot_at_s`` (the world
    time it booted at); the clock is also the wall clock (``sync_clock`` measures exactly). In
    ``lockstep`` a step's state is followed by the next only once a setpoint answers it."""

    clock: FakeClock
    start_enu_m: tuple[float, float, float]
    mass_kg: float = 1.0
    g_m_s2: float = 9.81
    ts_s: float = 0.02
    lockstep: bool = False
    boot_at_s: float = 0.0  # world time of the vehicle's boot (vehicle time 0)
    connect_failures: int = 0  # the first n connects fail...
    connect_takes_s: float = 0.0  # ...each after this long (the clock is advanced)
    takeoff_error: str | None = None
    engage_error: str | None = None
    hand_back_error: str | None = None
    lost_at_s: float = math.inf  # no heartbeat and no state from then on
    pilot_at_s: float = math.inf  # a pilot switches the vehicle out of OFFBOARD then
    on_state: Callable[[], None] | None = None
    calls: list[str] = field(default_factory=list)  # blocking calls made, in order
    setpoints: list[AttitudeThrustSetpoint] = field(default_factory=list)
    notices: list[tuple[float, str]] = field(default_factory=list)  # (clock time, notify text)
    mode: str = "manual"
    takeoff_alt_m: float | None = None  # the last takeoff's height above home
    heading_enu_rad: float = 0.0  # its yaw (attitude_q_enu_flu); the point mass ignores it
    simulator: bool = True  # connect() says: our simulator (False: a real autopilot)
    # Its origin (GeoPoint, connect() says) and, when it is given, the world the scenario's
    # start positions are in (``true_world``): its states are then in the frame set_world
    # gives it, None before (world = "from_vehicle"). Without: states in the world frame.
    origin: LatLonAlt | None = None
    true_world: LatLonAlt | None = None
    max_origin_distance_m: float = 1000.0
    armed: bool = False
    closed: bool = False

    def __post_init__(self) -> None:
        self.pos_enu_m: Vec3 = np.array(self.start_enu_m, dtype=np.float64)
        self.vel_enu_m_s: Vec3 = np.zeros(3)
        self._accel: Vec3 = np.zeros(3)
        self._connected = False
        self._k = 0  # index of the newest state (its time k ts_s)
        self._returned = -1  # index of the newest state returned
        self._answered = -1
        self.fresh = False  # a lockstep answer brought a new state (the link would wake the loop)
        self._shift: Vec3 | None = None if self.true_world is not None else np.zeros(3)

    # --- blocking calls -------------------------------------------------------------------------
    def connect(self, timeout_s: float) -> object:
        self.calls.append("connect")
        if self.connect_failures > 0:
            self.connect_failures -= 1
            self.clock.advance_to(self.clock.t_s + min(self.connect_takes_s, timeout_s))
            raise VehicleLinkError("no HEARTBEAT (fake)")
        self._connected = True
        return SimpleNamespace(kind="fake", simulator=self.simulator, origin=self.origin)

    def set_world(self, world: LatLonAlt) -> None:
        self.calls.append("set_world")
        assert self.origin is not None and self.true_world is not None
        mapped = enu_from_geodetic(world, self.origin)
        if math.hypot(*mapped) > self.max_origin_distance_m:
            raise VehicleLinkError(f"origin {math.hypot(*mapped):.0f} m from the world (fake)")
        # true world -> mapped world: a state's true position minus the origin's, plus mapped
        self._shift = mapped - enu_from_geodetic(self.true_world, self.origin)

    def takeoff(self, alt_m: float) -> None:
        self.calls.append("takeoff")
        self.takeoff_alt_m = alt_m
        if self.takeoff_error is not None:
            raise VehicleLinkError(self.takeoff_error)
        self.armed = True
        self.pos_enu_m[2] += alt_m  # a perfect climb from home

    def sync_clock(self, timeout_s: float) -> ClockSync:
        self.calls.append("sync_clock")
        return ClockSync(-self.boot_at_s, 0.0, 0.0, 1)

    def start_offboard(self, hover: AttitudeThrustSetpoint) -> None:
        self.calls.append("start_offboard")
        if self.engage_error is not None:
            raise VehicleLinkError(self.engage_error)
        self.mode = "offboard"

    def arm(self, stream: AttitudeThrustSetpoint | None = None) -> None:
        self.calls.append("arm")
        self.armed = True

    def hold(self) -> None:
        self._hand_back("hold")

    def land(self) -> None:
        self._hand_back("land")

    def _hand_back(self, mode: str) -> None:
        self.calls.append(mode)
        if self.hand_back_error is not None:
            raise VehicleLinkError(self.hand_back_error)
        self.mode = mode
        self._accel = np.zeros(3)

    # --- never blocking -------------------------------------------------------------------------
    def latest_state(self) -> OwnState | None:
        if not self._connected or not self.vehicle_alive() or self._shift is None:
            return None
        self._catch_up()
        if self._returned >= self._k:
            return None
        self._returned = self._k
        t_s = self._k * self.ts_s  # vehicle time
        return OwnState(t_s, self.pos_enu_m + self._shift, self.vel_enu_m_s.copy(), self._k)

    def send_setpoint(self, sp: AttitudeThrustSetpoint) -> None:
        self.setpoints.append(sp)
        if self.in_offboard():
            self._accel = _thrust_accel_enu_m_s2(sp, self.mass_kg, self.g_m_s2)
        if self.lockstep and sp.answers_seq == self._k and self._answered < self._k:
            self._answered = self._k
            self._integrate()
            self.fresh = True
            if self.on_state is not None:
                self.on_state()

    def vehicle_alive(self) -> bool:
        return self.clock.t_s < self.lost_at_s

    def in_offboard(self) -> bool | None:
        if not self._connected:
            return None
        if self.mode == "offboard" and self.clock.t_s >= self.pilot_at_s:
            self.mode = "position"  # the pilot's switch
            self._accel = np.zeros(3)
        return self.mode == "offboard"

    def mode_name(self) -> str:
        return f"mode {self.mode}"

    def notify(self, text: str) -> None:
        self.notices.append((self.clock.t_s, text))

    def attitude_q_enu_flu(self) -> Vec3 | None:
        h = self.heading_enu_rad / 2.0
        return np.array([math.cos(h), 0.0, 0.0, math.sin(h)]) if self._connected else None

    def latency_stats(self) -> dict[str, float]:
        return {"n": float(len(self.setpoints))}

    def close(self) -> None:
        self.closed = True

    # --- the simulated world ----------------------------------------------------------------------
    def next_state_at_s(self) -> float:
        """When the next new state comes by itself (real time: every ts_s; lockstep: never, an
        answer brings it at once and sets ``fresh``)."""
        if not self._connected or self.lockstep:
            return math.inf
        vt_s = self.clock.t_s - self.boot_at_s
        t_s = (math.floor(vt_s / self.ts_s + 1e-9) + 1) * self.ts_s + self.boot_at_s
        return t_s if t_s < self.lost_at_s else math.inf

    def _catch_up(self) -> None:
        if self.lockstep:
            return
        k_now = int(math.floor((self.clock.t_s - self.boot_at_s) / self.ts_s + 1e-9))
        while self._k < k_now:
            self._integrate()

    def _integrate(self) -> None:
        self.in_offboard()
        dt, a = self.ts_s, self._accel
        self.pos_enu_m = self.pos_enu_m + self.vel_enu_m_s * dt + 0.5 * a * dt * dt
        self.vel_enu_m_s = self.vel_enu_m_s + a * dt
        self._k += 1


class FakeNetwork:
    """The medium of FakeBus handles: every state put, and who is present."""

    def __init__(self) -> None:
        self.states: dict[int, list[NeighbourState]] = {}
        self.present: set[int] = set()
        self.listeners: list[Callable[[], None]] = []
        self.votes: dict[int, ClockVote] = {}
        self.world_votes: dict[int, WorldVote] = {}
        self.vote_puts = 0

    def join(self, vehicle_id: int) -> None:
        self.present.add(vehicle_id)
        self._changed()

    def leave(self, vehicle_id: int) -> None:
        self.present.discard(vehicle_id)
        self._changed()

    def put(self, state: NeighbourState) -> None:
        """A state on the network (a bus's publish, or a scripted neighbour's)."""
        self.states.setdefault(state.vehicle_id, []).append(state)
        self._changed()

    def bus(self, own_id: int, on_change: Callable[[], None] | None = None) -> FakeBus:
        return FakeBus(own_id, self, on_change)

    def _changed(self) -> None:
        for fn in tuple(self.listeners):
            fn()


class FakeBus:
    """ports.MissionBus on a FakeNetwork: its token is present from creation to ``close``."""

    def __init__(
        self, own_id: int, net: FakeNetwork, on_change: Callable[[], None] | None = None
    ) -> None:
        self.own_id = own_id
        self._net = net
        self.closed = False
        self.published = 0
        if on_change is not None:
            net.listeners.append(on_change)
        net.join(own_id)

    def publish(self, state: NeighbourState) -> None:
        if self.closed:
            raise NeighbourBusError(f"bus of vehicle {self.own_id} is closed")
        if state.vehicle_id != self.own_id:
            raise ValueError(f"bus of vehicle {self.own_id} cannot publish {state.vehicle_id}")
        self.published += 1
        self._net.put(state)

    def neighbours(self) -> Mapping[int, NeighbourState]:
        return {k: v[-1] for k, v in self._net.states.items() if k != self.own_id and v}

    def neighbours_at(self, seq: int) -> Mapping[int, NeighbourState]:
        out = {}
        for k, hist in self._net.states.items():
            if k == self.own_id or not hist:
                continue
            older = [s for s in hist if s.seq <= seq]
            out[k] = older[-1] if older else hist[-1]
        return out

    def has_step(self, seq: int, ids: Iterable[int]) -> bool:
        latest = self.neighbours()
        return all(i in latest and latest[i].seq >= seq for i in ids)

    def present_ids(self) -> set[int]:
        return self._net.present - {self.own_id}

    def counters(self) -> dict[str, int]:
        return {"accepted": sum(len(v) for k, v in self._net.states.items() if k != self.own_id)}

    def put_clock_vote(self, vote: ClockVote) -> None:
        if vote.vehicle_id != self.own_id:
            raise ValueError(f"bus of vehicle {self.own_id} cannot vote for {vote.vehicle_id}")
        self._net.votes[self.own_id] = vote
        self._net.vote_puts += 1
        self._net._changed()

    def clock_votes(self) -> Mapping[int, ClockVote]:
        return {k: v for k, v in self._net.votes.items() if k != self.own_id}

    def put_world_vote(self, vote: WorldVote) -> None:
        if vote.vehicle_id != self.own_id:
            raise ValueError(f"bus of vehicle {self.own_id} cannot vote for {vote.vehicle_id}")
        self._net.world_votes[self.own_id] = vote
        self._net._changed()

    def world_votes(self) -> Mapping[int, WorldVote]:
        return {k: v for k, v in self._net.world_votes.items() if k != self.own_id}

    def close(self) -> None:
        if not self.closed:
            self.closed = True
            self._net.leave(self.own_id)


class FakeWorld:
    """A clock, vehicles, a network and scheduled events; ``wait`` is a driver's wait."""

    def __init__(self) -> None:
        self.clock = FakeClock()
        self.network = FakeNetwork()
        self.vehicles: list[FakeVehicle] = []
        self._events: list[tuple[float, int, Callable[[], None]]] = []

    def vehicle(self, start_enu_m: tuple[float, float, float], **kw: object) -> FakeVehicle:
        v = FakeVehicle(self.clock, start_enu_m, **kw)  # type: ignore[arg-type]
        self.vehicles.append(v)
        return v

    def at(self, t_s: float, fn: Callable[[], None]) -> None:
        self._events.append((t_s, len(self._events), fn))
        self._events.sort()

    def wait(self, timeout_s: float) -> None:
        if any(v.fresh for v in self.vehicles):  # woken at once, as by the link's on_state
            for v in self.vehicles:
                v.fresh = False
            return
        now = self.clock.t_s
        until = min([now + timeout_s] + [v.next_state_at_s() for v in self.vehicles])
        if self._events:
            until = min(until, self._events[0][0])
        self.clock.advance_to(until)
        while self._events and self._events[0][0] <= self.clock.t_s:
            _, _, fn = self._events.pop(0)
            fn()


__all__ = ["FakeBus", "FakeClock", "FakeNetwork", "FakeVehicle", "FakeWorld"]
