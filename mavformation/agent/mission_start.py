"""The mission from "bus open" to offboard (mavformation/agent/mission.py's base class): the
derived world (mission_world.py), the ground start's takeoff and climb, the start-position and
disturbance refusals, the vehicle's clock and the agreed t = 0 (mission_clock.py), the wait for
it, and the engage with the vehicle's heading kept. Pure, as the mission: actions out, no I/O."""

from __future__ import annotations

import json
import logging
import math
from collections.abc import Callable
from dataclasses import replace
from typing import Literal

import numpy as np

from mavformation.agent.mission_clock import (
    VOTE_PERIOD_S,
    Agreed,
    AgreementConfig,
    ClockAgreement,
    ClockSync,
    Refused,
    mission_start_vehicle_s,
)
from mavformation.agent.mission_launcher_start import LauncherStart
from mavformation.agent.mission_protocol import (
    ALIVE_CHECK_S,
    AT_START_M,
    EXIT_CONFIG,
    EXIT_HOST,
    EXIT_NEIGHBOURS,
    EXIT_VEHICLE,
    START_LEAD_S,
    Action,
    MissionConfig,
    Op,
    OpDone,
    Phase,
    Run,
    Say,
    hover_setpoint,
    yaw_enu_rad,
)
from mavformation.agent.mission_world import (
    VOTE_PERIOD_S as WORLD_VOTE_PERIOD_S,
)
from mavformation.agent.mission_world import (
    WorldAgreement,
    WorldConfig,
    describe,
    lla,
)
from mavformation.agent.ports import (
    AttitudeThrustSetpoint,
    MissionBus,
    MissionLink,
    NeighbourBusError,
    OwnState,
    Vec3,
    VehicleLinkError,
)
from mavformation.launch.readiness import ready_line
from mavlink_common.geo import GeoPoint, LatLonAlt

log = logging.getLogger("mavformation.agent")
# Phases in which the world votes are still taken and re-published (until offboard).
_BEFORE_OFFBOARD = (Phase.WAITING_WORLD, Phase.WAITING_NEIGHBOURS, Phase.TAKING_OFF,
                    Phase.SYNCING, Phase.AGREEING, Phase.WAITING_START)  # fmt: skip


class MissionStart(LauncherStart):
    """What Mission (its subclass) owns and these states use."""

    cfg: MissionConfig
    link: MissionLink
    bus: MissionBus | None
    phase: Phase
    _start_enu_m: Vec3
    _deadline_s: float
    _last_state_s: float
    _last_own: OwnState | None
    _out: list[Action]
    _pending: Op | None
    _commanded: bool

    def _init_start(self, wall_clock: Callable[[], float]) -> None:
        self._wall = wall_clock
        # The mission start on the vehicle's clock (None: not agreed yet).
        self.start_s: float | None = 0.0 if self.cfg.lockstep else self.cfg.mission_start_s
        self._agreement: ClockAgreement | None = None
        self._t0_unix_s = 0.0
        self._next_vote_s = 0.0
        self._sync: ClockSync | None = None
        self._heading_enu_rad: float | None = None  # kept from the vehicle (keep_heading)
        self._climbing = False  # ground start: takeoff accepted, climbing to the start
        self._climbed = False
        self._origin: LatLonAlt | None = None  # the vehicle's origin, as connect learnt it
        self._world: WorldAgreement | None = None  # world = "from_vehicle"
        self._next_world_vote_s = 0.0

    # --- provided by Mission ------------------------------------------------------------------

    def _fail(self, line: str, code: int) -> None:
        raise NotImplementedError

    # --- the actions both use ----------------------------------------------------------------

    def _run(self, op: Op, arg: float | str | AttitudeThrustSetpoint | None = None) -> None:
        self._commanded = self._commanded or op in (Op.TAKEOFF, Op.ENGAGE)
        self._pending = op
        self._out.append(Run(op, arg))

    def _say(self, line: str, stream: Literal["out", "err"] = "out") -> None:
        self._out.append(Say(line, stream))

    # --- the world (world = "from_vehicle": mission_world.py) ------------------------------------

    def _bus_ready(self, now_s: float) -> None:
        """Vehicle reached and bus open: ready, in the launcher's one protocol; then the world
        (derived: the reference derives it, the others wait for it) and the neighbours."""
        c = self.cfg
        if not c.start_from_launcher:  # else: once it awaits t = 0 (mission_launcher_start.py)
            self._say(ready_line("agent", vehicle=c.vehicle_id))
        if c.world_from_vehicle is None:
            self._world_known(now_s)
            return
        wcfg = WorldConfig(c.vehicle_id, c.world_from_vehicle, c.group_ids, c.world_wait_s)
        self._world = w = WorldAgreement(wcfg, now_s)
        self.phase = Phase.WAITING_WORLD
        self._deadline_s = now_s + c.world_wait_s
        if w.is_reference:
            if self._origin is None:
                self._refuse_world("its vehicle sent no origin to derive the world from",
                                   EXIT_VEHICLE)  # fmt: skip
                return
            if not self._adopt_world(w.derive(self._origin, c.start_enu_m)):
                return
        self._next_world_vote_s = now_s
        self._wait_world(now_s)

    def _adopt_world(self, world: GeoPoint) -> bool:
        """Map the link into ``world`` (refused: the vehicle's origin too far from it)."""
        c = self.cfg
        try:
            self.link.set_world(world)
        except VehicleLinkError as exc:
            self._refuse_world(str(exc), EXIT_VEHICLE)
            return False
        said = {"from_vehicle": c.world_from_vehicle, "lat_deg": world.lat_deg,
                "lon_deg": world.lon_deg, "alt_m": world.alt_m}  # fmt: skip
        self._say(json.dumps({"vehicle": c.vehicle_id, "world": said}))
        log.info("vehicle %d: world %s from vehicle %s", c.vehicle_id, describe(world),
                 c.world_from_vehicle)  # fmt: skip
        return True

    def _refuse_world(self, why: str, code: int) -> None:
        """Refused, and said on the bus so that every agent refuses before anyone arms."""
        w, bus = self._world, self.bus
        if w is not None and bus is not None and not w.echoed:
            try:
                bus.put_world_vote(w.vote(why))
            except NeighbourBusError as exc:
                log.warning("vehicle %d: refusal not published: %s", self.cfg.vehicle_id, exc)
        self._fail(f"agent {self.cfg.vehicle_id}: refusing the world: {why}", code)

    def _world_duty(self, now_s: float) -> bool:
        """From the bus's opening to offboard: take the others' world votes (adopt the
        reference's, refuse on any disagreement) and re-publish ours. False: refused."""
        w, bus = self._world, self.bus
        if w is None or bus is None or self.phase not in _BEFORE_OFFBOARD:
            return True
        before = w.world
        outcome = w.step(now_s, bus.world_votes())
        if isinstance(outcome, Refused):
            self._refuse_world(outcome.reason, EXIT_NEIGHBOURS)
            return False
        if before is None and isinstance(outcome, GeoPoint) and not self._adopt_world(outcome):
            return False
        if now_s >= self._next_world_vote_s:
            self._next_world_vote_s = now_s + WORLD_VOTE_PERIOD_S
            try:
                bus.put_world_vote(w.vote())
            except NeighbourBusError as exc:
                self._fail(f"agent {self.cfg.vehicle_id}: {exc}", EXIT_HOST)
                return False
        return True

    def _wait_world(self, now_s: float) -> None:
        """WAITING_WORLD: until the world is known; in real time the reference's own vehicle must
        then stand at its start (east, north) in it, or its origin is not below its start."""
        w, c = self._world, self.cfg
        assert w is not None
        if w.world is None:
            return
        if w.is_reference and not c.lockstep:  # (lockstep: a state taken here would be lost)
            own = self.link.latest_state()
            if own is None:
                if now_s >= self._deadline_s:
                    self._refuse_world("no state from its vehicle", EXIT_VEHICLE)
                return
            self._last_own, self._last_state_s = own, now_s
            d = own.pos_enu_m[:2] - self._start_enu_m[:2]
            off_m = float(np.hypot(d[0], d[1]))
            if off_m > c.max_start_offset_m:
                self._refuse_world(
                    f"vehicle {c.vehicle_id} stands {off_m:.2f} m (east, north) from its start "
                    f"{list(c.start_enu_m)} in the world derived from its origin "
                    f"(max_start_offset_m = {c.max_start_offset_m:g} m): the derivation needs "
                    "its origin on the ground below its start (where it booted)",
                    EXIT_VEHICLE,
                )
                return
        self._world_known(now_s)

    def _world_known(self, now_s: float) -> None:
        self.phase = Phase.WAITING_NEIGHBOURS
        self._deadline_s = now_s + self.cfg.neighbour_wait_s

    # --- the states ---------------------------------------------------------------------------

    def _after_takeoff(self, now_s: float) -> None:
        c = self.cfg
        if c.lockstep:
            self._engage()
        elif c.ground_start and not self._climbed:  # real time: wait until at the start
            self.phase = Phase.TAKING_OFF
            self._climbing = True
            self._deadline_s = now_s + c.climb_wait_s
            self._last_state_s = now_s
            self._climb(now_s)
        elif c.start_from_launcher and self.start_s is None:
            self._await_launcher(now_s)
        elif self.start_s is None:  # t = 0 agreed over the bus
            group = c.group_ids or tuple(sorted({c.vehicle_id, *c.rule_ids}))
            world = c.world_lla if self._world is None or self._world.world is None else (
                lla(self._world.world))  # fmt: skip
            acfg = AgreementConfig(c.vehicle_id, group, c.clock_lead_s, START_LEAD_S + 0.5,
                                   c.clock_wait_s, world)  # fmt: skip
            self._agreement = ClockAgreement(acfg, self._wall())
            off = self._start_offset_m()
            if off is not None and off > c.max_start_offset_m:  # the others refuse too
                self._refuse_start(off)
                return
            # The vehicle's clock first (its probes take ~0.4 s), then the vote: once t = 0 is
            # agreed, it only has to be mapped.
            self.phase = Phase.SYNCING
            self._run(Op.SYNC_CLOCK, 2.0)
        else:  # real time: on the vehicle's clock, until just before the mission start
            self.phase = Phase.WAITING_START
            self._last_state_s = now_s
            self._wait_start(now_s)

    def _disturbances_refused(self, info: object) -> bool:
        """A scenario disturbance on a vehicle that is not our simulator is never dropped
        silently: refused (exit 2) unless ignore_disturbances."""
        c = self.cfg
        if not c.disturbances or c.ignore_disturbances or getattr(info, "simulator", True):
            return False
        self._fail(
            f"agent {c.vehicle_id}: the scenario's disturbance {c.disturbances[0]} cannot be "
            "applied on this autopilot (the agent does not set SIH_WIND_*/SIM_WIND_*): "
            "refusing the scenario here; --disturbances ignore flies it without",
            EXIT_CONFIG,
        )
        return True

    def _start_offset_m(self) -> float | None:
        """How far the vehicle is from its start position now (None: no state yet)."""
        own = self.link.latest_state()
        if own is not None:
            self._last_own = own
        last = self._last_own
        return None if last is None else float(np.linalg.norm(last.pos_enu_m - self._start_enu_m))

    def _refuse_start(self, off_m: float) -> None:
        c = self.cfg
        why = (
            f"vehicle {c.vehicle_id} is {off_m:.2f} m from its start position "
            f"{list(c.start_enu_m)} (max_start_offset_m = {c.max_start_offset_m:g} m)"
        )
        if self._agreement is not None and self.bus is not None:
            self.bus.put_clock_vote(self._agreement.vote(why))
        self._fail(f"agent {c.vehicle_id}: refusing to start: {why}", EXIT_VEHICLE)

    def _climb(self, now_s: float) -> None:
        """Ground start, real time: ready for t = 0 once at the start position (or refused)."""
        off = self._start_offset_m()
        if off is not None:
            self._last_state_s = now_s
            if off < AT_START_M:
                self._climbed = True
                self._after_takeoff(now_s)
                return
        if now_s >= self._deadline_s:
            if off is None:
                self._fail(f"agent {self.cfg.vehicle_id}: no state while climbing", EXIT_VEHICLE)
            else:
                self._refuse_start(off)

    def _agree(self, now_s: float) -> None:
        """Vote until t = 0 is agreed (mission_clock.py), then map it to the vehicle clock."""
        ag, bus = self._agreement, self.bus
        assert ag is not None and bus is not None
        vote, outcome = ag.step(self._wall(), bus.clock_votes())
        if now_s >= self._next_vote_s or outcome is not None:
            self._next_vote_s = now_s + VOTE_PERIOD_S
            try:
                bus.put_clock_vote(vote)
            except NeighbourBusError as exc:
                self._fail(f"agent {self.cfg.vehicle_id}: {exc}", EXIT_HOST)
                return
        if isinstance(outcome, Refused):
            self._fail(f"agent {self.cfg.vehicle_id}: {outcome.reason}", EXIT_NEIGHBOURS)
        elif isinstance(outcome, Agreed):
            self._t0_unix_s = outcome.t0_unix_s
            self._started_clock(now_s)

    def _synced(self, now_s: float, ev: OpDone) -> None:
        vid = self.cfg.vehicle_id
        if ev.error is not None or not isinstance(ev.result, ClockSync):
            self._fail(f"agent {vid}: vehicle clock not measured: {ev.error}", EXIT_VEHICLE)
            return
        self._sync = ev.result
        self.phase = Phase.AGREEING
        self._next_vote_s = now_s
        self._agree(now_s)

    def _started_clock(self, now_s: float) -> None:
        vid, sync = self.cfg.vehicle_id, self._sync
        assert sync is not None
        self.start_s = mission_start_vehicle_s(self._t0_unix_s, sync)
        clock = {"t0_unix_s": round(self._t0_unix_s, 6), "mission_start_s": round(self.start_s, 6),
                 "offset_s": round(sync.offset_s, 6), "uncertainty_s": round(sync.uncertainty_s, 6),
                 "rtt_s": round(sync.rtt_s, 6), "probes": sync.probes}  # fmt: skip
        self._say(json.dumps({"vehicle": vid, "clock": clock}))
        log.info("vehicle %d: t = 0 at %.3f (Unix), %.3f s on its clock", vid, self._t0_unix_s,
                 self.start_s)  # fmt: skip
        self.phase = Phase.WAITING_START
        self._last_state_s = now_s
        self._wait_start(now_s)

    def _wait_start(self, now_s: float) -> None:
        if self.start_s is None:
            self._launcher_wait(now_s)
            return
        ag, bus = self._agreement, self.bus
        if ag is not None and bus is not None and now_s >= self._next_vote_s:
            self._next_vote_s = now_s + VOTE_PERIOD_S  # others may still be counting confirms
            try:
                bus.put_clock_vote(ag.vote())
            except NeighbourBusError as exc:
                self._fail(f"agent {self.cfg.vehicle_id}: {exc}", EXIT_HOST)
                return
        own = self.link.latest_state()
        if own is None:
            if now_s - self._last_state_s >= ALIVE_CHECK_S:
                self._last_state_s = now_s
                if not self.link.vehicle_alive():  # engaging will say what failed
                    self._engage()
            return
        self._last_state_s = now_s
        self._last_own = own
        assert self.start_s is not None
        if own.t_s >= self.start_s - START_LEAD_S:
            self._engage()

    def _engage(self) -> None:
        if not self.cfg.lockstep and self._last_own is not None:  # refuse, do not warn
            off = float(np.linalg.norm(self._last_own.pos_enu_m - self._start_enu_m))
            if off > self.cfg.max_start_offset_m:
                self._refuse_start(off)
                return
        hover = self.cfg.hover
        q = self.link.attitude_q_enu_flu() if self.cfg.keep_heading else None
        if q is not None:  # fly at the heading the vehicle has, not a turn to the scenario's
            c, self._heading_enu_rad = self.cfg, yaw_enu_rad(q)
            hover = hover_setpoint(c.mass_kg, c.g_m_s2, self._heading_enu_rad)
            self.cfg = replace(c, hover=hover)
            log.info("vehicle %d: keeping its heading %.1f deg (ENU)", c.vehicle_id,
                     math.degrees(self._heading_enu_rad))  # fmt: skip
        self.phase = Phase.ENGAGING
        self._run(Op.ENGAGE, hover)
