"""One vehicle's mission as a state machine: pure, event driven, never blocking.

``Mission.poll(now_s, events) -> Poll`` is the whole mission of `mavformation agent`, for one
vehicle, whatever drives it (mavformation/agent/mission_driver.py: one loop for one agent or a
host's K agents; tests: fakes and a simulated clock). ``now_s`` is the driver's monotonic wall
clock; the mission clock is the vehicle's (its states' ``t_s`` minus the mission start on the
vehicle's clock: agreed over the bus and mapped with the link's clock offset,
mavformation/agent/mission_clock.py, or ``mission_start_s`` when given; 0 in lockstep).

States (docs/agent_mavlink.md, docs/lockstep.md):

    CONNECTING -> OPENING_BUS -> [WAITING_WORLD] -> WAITING_NEIGHBOURS -> [TAKING_OFF]
        -> [SYNCING -> AGREEING] -> [WAITING_START] -> ENGAGING
        -> FLYING (lockstep: PARKED until the rule neighbours' states of the step)
        -> HANDING_BACK -> DONE

What may block (connect, open the bus, takeoff, offboard + arm, hand-back) is asked for with a
``Run`` action; its outcome comes back as an ``OpDone`` event. Everything else the mission does
itself on its ports without blocking: read the newest own state, publish it, solve (the control
law, mavformation/agent/control.py), send the setpoint, check heartbeat and mode. Lines for
stdout/stderr and telemetry rows are actions too (``Say``, ``Record``), so the mission does no I/O
of its own. Exit status: mission_protocol's EXIT_* (docs/mission.md).
"""

from __future__ import annotations

import json
import logging
import math
import time
from collections.abc import Callable, Sequence
from dataclasses import replace

import numpy as np

from mavformation.agent.control import FormationAgent, StepReport
from mavformation.agent.mission_protocol import (
    ALIVE_CHECK_S,
    EXIT_HOST,
    EXIT_LEFT_OFFBOARD,
    EXIT_NEIGHBOURS,
    EXIT_OK,
    EXIT_VEHICLE,
    REPUBLISH_S,
    RETRY_MARGIN_S,
    Action,
    BusOpened,
    Close,
    CloseTelemetry,
    Event,
    MissionClock,
    MissionConfig,
    Op,
    OpDone,
    OpenTelemetry,
    Phase,
    Poll,
    Record,
    Stop,
    status_line,
    with_heading,
)
from mavformation.agent.mission_start import MissionStart
from mavformation.agent.ports import (
    MissionBus,
    MissionLink,
    NeighbourBusError,
    NeighbourState,
    OwnState,
    Vec3,
)

log = logging.getLogger("mavformation.agent")


class Mission(MissionStart):
    def __init__(
        self,
        cfg: MissionConfig,
        agent: FormationAgent,
        link: MissionLink,
        wall_clock: Callable[[], float] = time.time,
    ) -> None:
        """``wall_clock``: Unix time, shared by the swarm's hosts (NTP), for the agreed t = 0."""
        self.cfg = cfg
        self.agent = agent
        self.link = link
        self.bus: MissionBus | None = None
        self.clock = MissionClock()
        self.phase = Phase.CONNECTING
        self._start_enu_m: Vec3 = np.asarray(cfg.start_enu_m, dtype=np.float64)
        self._out: list[Action] = []
        self._exit: int | None = None
        self._pending: Op | None = None
        self._started = False
        self._stop = False
        self._connected = False
        self._deadline_s = 0.0  # connect retry / neighbour wait / lockstep step wait
        self._last_state_s = 0.0  # driver time of the last own state (alive checks)
        self._last_own: OwnState | None = None
        self._commanded = False  # a takeoff or offboard was asked for: hand back at the end
        self._parked: OwnState | None = None
        self._republish_s = 0.0
        self._end_code = EXIT_OK
        self._next_status = 0.0
        self._last_own_t_s: float | None = None
        self.steps = 0
        self.misses = 0  # lockstep: steps solved without every rule neighbour's state of the step
        self.stale_steps = 0  # steps solved with a rule neighbour's state flagged stale
        self.own_missed = 0  # control steps never solved (gaps of the vehicle's clock, in ts_s)
        self.left_offboard = False
        self.last_rep: StepReport | None = None
        self._init_start(wall_clock)

    @property
    def waits_on_bus(self) -> bool:
        """Whether a neighbour's state or token can move the mission on now (the bus's callback
        wakes the loop only then: in real-time flight the own states pace it)."""
        waiting = (Phase.OPENING_BUS, Phase.WAITING_WORLD, Phase.WAITING_NEIGHBOURS, Phase.AGREEING)
        return self.phase in waiting or bool(self._parked)

    # --- the one entry point ------------------------------------------------------------------

    def poll(self, now_s: float, events: Sequence[Event] = ()) -> Poll:
        """Take the events, do what is due, say what to run next and when to poll again."""
        if self.phase is Phase.DONE:
            return Poll((), self._exit, math.inf)
        if not self._started:
            self._started = True
            self._deadline_s = now_s + self.cfg.connect_timeout_s
            self._run(Op.CONNECT, self.cfg.connect_timeout_s)
        for ev in events:
            self._on_event(now_s, ev)
        if self._pending is None and self._exit is None:
            if self._stop:
                self._stopped()
            else:
                self._advance(now_s)
        actions, self._out = tuple(self._out), []
        return Poll(actions, self._exit, self._wake_at(now_s))

    # --- events -------------------------------------------------------------------------------

    def _on_event(self, now_s: float, ev: Event) -> None:
        if isinstance(ev, Stop):
            self._stop = True
        elif isinstance(ev, BusOpened):
            self.bus = ev.bus
        elif isinstance(ev, OpDone):
            if ev.op is not self._pending:
                raise ValueError(f"{ev.op.value} done while {self._pending} was pending")
            self._pending = None
            if ev.op is Op.SYNC_CLOCK and not self._stop:
                self._synced(now_s, ev)
            else:
                self._op_done(now_s, ev)
        else:  # StartGiven: the launcher's t = 0 (mission_launcher_start.py)
            self._start_given(now_s, ev.mission_start_s)

    def _op_done(self, now_s: float, ev: OpDone) -> None:
        vid, err = self.cfg.vehicle_id, ev.error
        if self._stop and ev.op is not Op.HAND_BACK:  # asked to stop while it ran: no further
            self._connected = self._connected or (ev.op is Op.CONNECT and err is None)
            self._stopped()
        elif ev.op is Op.CONNECT:
            if err is None:
                self._connected, self._origin = True, getattr(ev.result, "origin", None)
                if self._disturbances_refused(ev.result):
                    return
                self._run(Op.OPEN_BUS)
                self.phase = Phase.OPENING_BUS
            elif self.cfg.retry_connect and self._deadline_s - now_s >= RETRY_MARGIN_S:
                log.warning("vehicle %s: %s; trying again", vid, err)
                self._run(Op.CONNECT, max(0.5, self._deadline_s - now_s))
            else:
                self._fail(f"agent {vid}: vehicle not reached: {err}", EXIT_VEHICLE)
        elif ev.op is Op.OPEN_BUS:
            if err is not None or self.bus is None:
                self._fail(f"agent {vid}: {err}", EXIT_HOST)
            else:
                self._bus_ready(now_s)
        elif ev.op is Op.TAKEOFF:
            if err is not None:
                self._fail(f"agent {vid}: takeoff refused: {err}", EXIT_VEHICLE)
            else:
                self._after_takeoff(now_s)
        elif ev.op is Op.ENGAGE:
            if err is not None:
                self._fail(f"agent {vid}: vehicle refused offboard/arm: {err}", EXIT_VEHICLE)
            else:
                self.phase = Phase.FLYING
                self._last_state_s = now_s
        elif ev.op is Op.HAND_BACK:
            if err is not None:
                log.warning("hand-back failed: %s", err)
            self._close()

    # --- the states ---------------------------------------------------------------------------

    def _advance(self, now_s: float) -> None:
        if not self._world_duty(now_s):
            return
        if self.phase is Phase.WAITING_WORLD:
            self._wait_world(now_s)
        elif self.phase is Phase.WAITING_NEIGHBOURS:
            self._wait_neighbours(now_s)
        elif self.phase is Phase.TAKING_OFF and self._climbing:
            self._climb(now_s)
        elif self.phase is Phase.AGREEING:
            self._agree(now_s)
        elif self.phase is Phase.WAITING_START:
            self._wait_start(now_s)
        elif self.phase is Phase.FLYING:
            self._fly(now_s)

    def _wait_neighbours(self, now_s: float) -> None:
        c = self.cfg
        assert self.bus is not None
        if not set(c.rule_ids) <= self.bus.present_ids():
            if now_s >= self._deadline_s:
                ids, wait_s = list(c.rule_ids), c.neighbour_wait_s
                msg = f"agent {c.vehicle_id}: neighbours {ids} not present after {wait_s} s"
                msg += f": {c.neighbour_hint}" if c.neighbour_hint else ""
                self._fail(msg, EXIT_NEIGHBOURS)
            return
        if c.ground_start:
            # The climb's height is above the vehicle's home (where it stands now), never an
            # altitude computed from [world]: wait for a state to know where it stands.
            own = self.link.latest_state()
            if own is None:
                return
            self._last_own, self._last_state_s = own, now_s
            self._out.append(OpenTelemetry())
            self.phase = Phase.TAKING_OFF
            self._run(Op.TAKEOFF, float(self._start_enu_m[2] - own.pos_enu_m[2]))
            return
        self._out.append(OpenTelemetry())
        self._after_takeoff(now_s)

    def _fly(self, now_s: float) -> None:
        try:
            if self._parked is not None and not self._unpark(now_s):
                return
            raw = self.link.latest_state()
            if raw is None:
                if now_s - self._last_state_s >= ALIVE_CHECK_S:
                    self._last_state_s = now_s
                    if not self.link.vehicle_alive():
                        vid = self.cfg.vehicle_id
                        self._fail(f"agent {vid}: vehicle lost (no heartbeat)", EXIT_VEHICLE)
                return
            self._last_state_s = now_s
            own = self._begin_step(raw)
            if own is None:
                return
            assert self.bus is not None
            if self.cfg.lockstep and self.cfg.rule_ids:
                self._parked = own  # first: a state arriving from now on wakes the loop
                if not self.bus.has_step(own.seq, self.cfg.rule_ids):
                    self._deadline_s = now_s + self.cfg.step_timeout_s
                    self._republish_s = now_s + REPUBLISH_S
                    return
                self._parked = None
            self._finish_step(own)
        except NeighbourBusError as exc:
            self._fail(f"agent {self.cfg.vehicle_id}: {exc}", EXIT_HOST)

    def _unpark(self, now_s: float) -> bool:
        """Lockstep: whether the parked step is solved (its neighbours' states in, or too late)."""
        own, bus, vid = self._parked, self.bus, self.cfg.vehicle_id
        assert own is not None and bus is not None
        if not bus.has_step(own.seq, self.cfg.rule_ids):
            if now_s < self._deadline_s:
                if now_s >= self._republish_s:  # the state _begin_step published, again
                    self._republish_s = now_s + REPUBLISH_S
                    bus.publish(NeighbourState.of(vid, own, self.agent.leg_status()))
                return False
            log.warning("step %d: neighbours late, solving with their last states", own.seq)
            self.misses += 1
        self._parked = None
        self._finish_step(own)
        return self.phase is Phase.FLYING

    def _begin_step(self, raw: OwnState) -> OwnState | None:
        """A new own state: count gaps, publish it; before t = 0 hover in place (None: no step)."""
        c, start_s = self.cfg, self.start_s
        assert start_s is not None
        own = replace(raw, t_s=max(raw.t_s - start_s, 0.0))
        last, self._last_own_t_s = self._last_own_t_s, raw.t_s
        if last is not None and raw.t_s > last:
            self.own_missed += max(0, round((raw.t_s - last) / c.ts_s) - 1)
        self.clock.t_s = own.t_s
        assert self.bus is not None
        self.bus.publish(self.agent.published(own))
        if raw.t_s < start_s:
            # Offboard taken just before t = 0: hover until the mission starts (the MPC would
            # already chase the moving reference), nothing recorded.
            self.link.send_setpoint(replace(c.hover, t_s=own.t_s, answers_seq=own.seq))
            return None
        return own

    def _finish_step(self, own: OwnState) -> None:
        """Solve and answer the step (neighbours: lockstep's of this step, else the latest),
        record it, and end the mission at its duration."""
        c = self.cfg
        if self.link.in_offboard() is False:
            # The vehicle left the mode we fly in without our asking: its failsafe (our setpoints
            # stalled) or a pilot or GCS took over. Never fight that by re-engaging: stop
            # commanding, say so, and leave the vehicle in the mode it chose.
            self.left_offboard = True
            self._say(
                f"agent {c.vehicle_id}: the vehicle left offboard at t = {own.t_s:.2f} s "
                f"({self.link.mode_name()}); not re-engaging, stopping",
                "err",
            )
            self._end(EXIT_LEFT_OFFBOARD)
            return
        assert self.bus is not None
        nbs = self.bus.neighbours_at(own.seq) if c.lockstep else self.bus.neighbours()
        sp, rep = self.agent.step(own, nbs)
        if self._heading_enu_rad is not None:
            sp = with_heading(sp, rep.u_enu_m_s2, c, self._heading_enu_rad)
        self.link.send_setpoint(sp)
        self.steps += 1
        if rep.stale:
            self.stale_steps += 1
        self.last_rep = rep
        self._out.append(Record(rep, self.agent.leg_status()[0]))
        if own.t_s >= self._next_status:
            self._next_status = own.t_s + c.status_period_s
            extra: dict[str, object] = {"stale": list(rep.stale), "misses": self.misses,
                                         "stale_steps": self.stale_steps,
                                         "own_missed": self.own_missed}  # fmt: skip
            self._say(status_line(c.vehicle_id, rep, "offboard", extra))
        if own.t_s >= c.duration_s - 1e-9:
            self._end(EXIT_OK)

    # --- endings ------------------------------------------------------------------------------

    def _stopped(self) -> None:
        """Stop asked (and no operation pending): end as the flight would, with status 0."""
        self._parked = None
        self._end(EXIT_OK)

    def _end(self, code: int) -> None:
        """The flight is over: the ``done`` line (if any step was flown), then hand back."""
        if self.last_rep is not None:
            self._say(
                json.dumps(
                    {"vehicle": self.cfg.vehicle_id, "done": True, "steps": self.steps,
                     "misses": self.misses, "stale_steps": self.stale_steps,
                     "own_missed": self.own_missed, "latency_ms": self.link.latency_stats()}
                )
            )  # fmt: skip
        self._finish(code)

    def _fail(self, line: str, code: int) -> None:
        self._say(line, "err")
        self._finish(code)

    def _finish(self, code: int) -> None:
        """Flush the telemetry, hand the vehicle back (hold or land) unless it is unreachable or
        left us, then close."""
        self._end_code = code
        self._parked = None
        self._out.append(CloseTelemetry())
        flown = self._commanded and not self.left_offboard
        if self._connected and flown and self.link.vehicle_alive():
            self.phase = Phase.HANDING_BACK
            self._run(Op.HAND_BACK, self.cfg.end_action)
        else:
            self._close()

    def _close(self) -> None:
        bus = self.bus
        if bus is not None:
            self._say(json.dumps({"vehicle": self.cfg.vehicle_id, "bus": bus.counters()}))
        self._out.append(Close())
        self.phase = Phase.DONE
        self._exit = self._end_code

    # --- helpers ------------------------------------------------------------------------------

    def _wake_at(self, now_s: float) -> float:
        if self.phase is Phase.DONE:
            return math.inf
        if self._pending is not None:
            return now_s + ALIVE_CHECK_S  # woken by the op's completion
        if self._parked is not None:
            return min(self._republish_s, self._deadline_s)
        if self.phase is Phase.WAITING_WORLD and self._world is not None:
            return self._world.wake_at_s(now_s)
        if self.phase is Phase.WAITING_NEIGHBOURS:
            return min(self._deadline_s, now_s + ALIVE_CHECK_S)
        if self.phase is Phase.AGREEING and self._agreement is not None:
            wall = self._wall()
            return now_s + max(0.0, self._agreement.wake_at_s(wall) - wall)
        if self.phase is Phase.WAITING_START and self._agreement is not None:
            return min(max(self._last_state_s + ALIVE_CHECK_S, now_s), self._next_vote_s)
        return max(self._last_state_s + ALIVE_CHECK_S, now_s)
