"""`mavformation agent`: one vehicle's agent as a process (MAVLink to its vehicle, Zenoh to others).

Sequence: connect to the vehicle (handshake: thrust scale, origin), open the Zenoh bus, wait for
the neighbours named by this vehicle's collision rules, then
- lockstep: take offboard and arm (time is frozen until the first answer), and for every step k:
  read state k, publish it, wait (bounded) for every rule neighbour's state k, solve, answer k;
- real time: wait on the vehicle's clock for the mission start (``--mission-start-s`` of vehicle
  time; the vehicle holds its start meanwhile), take offboard and arm, then solve on every new
  LOCAL_POSITION_NED (event driven).
The mission clock is vehicle time minus the mission start; states on the bus carry it. At the end
of the mission, on SIGINT/SIGTERM, or when the vehicle is lost, the agent hands the vehicle back
(hold, or land) and flushes its telemetry. Exit status: 0 done, 2 bad configuration, 3 vehicle
lost or refused, 4 neighbours never appeared, 5 the vehicle left offboard by itself (its failsafe,
or a pilot/GCS mode change): the agent stops commanding and does not re-engage.
"""

from __future__ import annotations

import json
import logging
import os
import signal
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Literal, TextIO

import numpy as np
import zenoh

from mavformation.adapters.mavlink_config import MavlinkLinkConfig
from mavformation.adapters.mavlink_link import MavlinkVehicleLink
from mavformation.adapters.mavlink_session import LinkError
from mavformation.adapters.zenoh_bus import ZenohNeighbourBus, ZenohSessionConfig
from mavformation.agent import AgentConfig, FormationAgent, StepReport
from mavformation.config_schema import Scenario
from mavformation.core.formation import VirtualStructure
from mavformation.core.thrust import attitude_from_input
from mavformation.faults import FaultSpec
from mavformation.ports import AttitudeThrustSetpoint, NeighbourState, OwnState
from mavformation.readiness import ready_line
from mavformation.telemetry import TelemetryWriter

log = logging.getLogger("mavformation.agent")

EXIT_OK, EXIT_CONFIG, EXIT_VEHICLE, EXIT_NEIGHBOURS, EXIT_LEFT_OFFBOARD = 0, 2, 3, 4, 5


@dataclass(frozen=True)
class AgentOptions:
    scenario: Scenario
    vehicle_id: int
    api_port: int  # our UDP port: the vehicle's API stream arrives here (PX4: 14540 + instance)
    zenoh: ZenohSessionConfig
    swarm: str = "default"
    lockstep: bool = False
    mission_start_s: float = 0.0  # vehicle time of the mission's t = 0 (lockstep: 0)
    out_dir: Path | None = None
    end_action: Literal["hold", "land"] = "hold"
    step_timeout_s: float = 2.0  # lockstep: longest wait for a neighbour's state of a step
    neighbour_wait_s: float = 30.0  # longest wait for the rule neighbours to appear
    connect_timeout_s: float = 20.0
    status_period_s: float = 1.0  # JSON status lines on stdout
    autopilot: Literal["auto", "px4", "ardupilot"] = "auto"
    hover_thrust_norm: float | None = None  # override for autopilots without a hover parameter
    exit_with_parent: bool = False  # stop (hand back, flush) if the launching process dies
    zenoh_faults: FaultSpec | None = None  # injected on the bus's receive path (tests, drills)
    fault_seed: int | None = None
    signing_key: bytes | None = field(default=None, repr=False)  # MAVLink 2 signing (32 bytes)


class _Clock:
    """The mission clock for the bus's staleness checks: the last own state's mission time."""

    def __init__(self) -> None:
        self.t_s = 0.0

    def now_s(self) -> float:
        return self.t_s


def _status_line(vid: int, rep: StepReport, mode: str, extra: dict[str, object]) -> str:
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


class AgentProcess:
    def __init__(self, opts: AgentOptions) -> None:
        self.opts = opts
        sc = opts.scenario
        vspec = next(v for v in sc.vehicles if v.vehicle_id == opts.vehicle_id)
        self.rule_ids = sorted({r.neighbour_id for r in vspec.collision if r.enabled})
        self._start_enu_m = np.asarray(vspec.start_enu_m, dtype=np.float64)
        self.agent = FormationAgent(
            AgentConfig(opts.vehicle_id, sc.controller, vspec.collision),
            VirtualStructure(sc.formation),
        )
        c = sc.controller
        att = attitude_from_input(np.zeros(3), c.mass_kg, c.g_m_s2, c.heading_enu_rad)
        self._hover = AttitudeThrustSetpoint(0.0, att.thrust_n, att.q_enu_flu, -1)  # level, m g
        self.stop = threading.Event()
        self.clock = _Clock()
        self.steps = 0
        self.misses = 0  # lockstep: steps solved without every neighbour's state of that step
        self.stale_steps = 0  # steps solved with a rule neighbour's state flagged stale
        # Control steps without a solve: own states lost on the link or overtaken by a newer
        # one while solving (gaps of the vehicle's clock, in controller periods ts_s).
        self.own_missed = 0
        self._last_own_t_s: float | None = None
        self._next_status = 0.0
        self.last_rep: StepReport | None = None
        self.left_offboard = False  # the vehicle left offboard without our asking
        self.bus: ZenohNeighbourBus | None = None
        self.writer: TelemetryWriter | None = None

    def _mission_state(self, own: OwnState) -> OwnState:
        t = own.t_s - self.opts.mission_start_s
        return replace(own, t_s=max(t, 0.0))

    def link_config(self) -> MavlinkLinkConfig:
        o, sc = self.opts, self.opts.scenario
        return MavlinkLinkConfig(
            mass_kg=sc.controller.mass_kg,
            g_m_s2=sc.controller.g_m_s2,
            world_ref=sc.world,
            listen_port=o.api_port,
            vehicle_sysid=o.vehicle_id,
            autopilot=o.autopilot,
            hover_thrust_norm=o.hover_thrust_norm,
            signing_key=o.signing_key,
            # Commands are retried: under 10 % loss each way a try fails ~19 % of the time.
            command_retries=5,
        )

    def open_bus(self, session: zenoh.Session | None = None) -> ZenohNeighbourBus:
        """This agent's bus: its own session (``opts.zenoh``), or ``session`` shared."""
        o = self.opts
        return ZenohNeighbourBus(
            o.vehicle_id,
            o.swarm,
            o.zenoh,
            self.clock,
            faults=o.zenoh_faults,
            fault_seed=o.fault_seed,
            session=session,
        )

    def run(
        self,
        make_link: Callable[[MavlinkLinkConfig], MavlinkVehicleLink] = MavlinkVehicleLink,
        make_bus: Callable[[], ZenohNeighbourBus] | None = None,
    ) -> int:
        """The whole life of the agent, blocking (one agent per thread): set up, fly, hand back."""
        link = make_link(self.link_config())
        try:
            ready = self.setup(link, make_bus or self.open_bus)
            if isinstance(ready, int):
                return ready
            return self._loop(link, ready)
        finally:
            self.teardown(link)

    def setup(
        self, link: MavlinkVehicleLink, make_bus: Callable[[], ZenohNeighbourBus]
    ) -> ZenohNeighbourBus | int:
        """Connect, open the bus, wait for the rule neighbours, (take off,) wait for the mission
        start (real time), take offboard and arm: the bus to fly with, or an exit status (the
        caller then calls ``teardown``, as after the flight)."""
        o = self.opts
        try:
            info = link.connect(o.connect_timeout_s)
        except LinkError as exc:
            self.err(f"agent {o.vehicle_id}: vehicle not reached: {exc}")
            return EXIT_VEHICLE
        log.info("vehicle %d: %s, max thrust %.2f N", info.sysid, info.kind, info.max_thrust_n)
        self.bus = bus = make_bus()
        self.out(ready_line("agent", vehicle=o.vehicle_id))  # mavformation/readiness.py
        if self.rule_ids and not bus.wait_present(self.rule_ids, o.neighbour_wait_s):
            self.err(
                f"agent {o.vehicle_id}: neighbours {self.rule_ids} not present after "
                f"{o.neighbour_wait_s} s"
            )
            return EXIT_NEIGHBOURS
        if o.out_dir is not None:
            o.out_dir.mkdir(parents=True, exist_ok=True)
            self.writer = TelemetryWriter(o.out_dir / f"agent_{o.vehicle_id}.csv", flush_every=50)
        if o.scenario.start == "ground":
            try:  # climb to the start position with the vehicle's own takeoff
                link.takeoff(o.scenario.world.alt_m + float(self._start_enu_m[2]))
            except LinkError as exc:
                self.err(f"agent {o.vehicle_id}: takeoff refused: {exc}")
                return EXIT_VEHICLE
        if not o.lockstep:
            at_start = self._wait_mission_start(link)
            if self.stop.is_set():
                return EXIT_OK
            if not at_start:
                log.warning("mission starts with vehicle %d off its start position", o.vehicle_id)
        try:
            link.start_offboard(self._hover)
            link.arm(self._hover)
        except LinkError as exc:
            self.err(f"agent {o.vehicle_id}: vehicle refused offboard/arm: {exc}")
            return EXIT_VEHICLE
        return bus

    def teardown(self, link: MavlinkVehicleLink) -> None:
        """Flush the telemetry, hand the vehicle back (hold or land; not if it left us), close
        link and bus."""
        o = self.opts
        if self.writer is not None:
            self.writer.close()
        try:
            if link.info is not None and link.vehicle_alive() and not self.left_offboard:
                (link.land if o.end_action == "land" else link.hold)()
        except LinkError as exc:
            log.warning("hand-back failed: %s", exc)
        link.close()
        bus = self.bus
        if bus is not None:
            counters = bus.counters()
            bus.close()
            self.out(json.dumps({"vehicle": o.vehicle_id, "bus": counters}))

    def out(self, line: str) -> None:
        """One line on stdout, in one write (agents of a host share the stream)."""
        _write_line(sys.stdout, line)

    def err(self, line: str) -> None:
        _write_line(sys.stderr, line)

    def _count_own_missed(self, t_s: float) -> None:
        last, self._last_own_t_s = self._last_own_t_s, t_s
        if last is not None and t_s > last:
            self.own_missed += max(0, round((t_s - last) / self.opts.scenario.controller.ts_s) - 1)

    def _wait_mission_start(self, link: MavlinkVehicleLink) -> bool:
        """Wait on the vehicle's clock until just before the mission start; whether the vehicle
        is then within 0.3 m of its start position (a ground start has climbed there)."""
        lead_s = 1.0  # offboard needs ~0.6 s of setpoint stream before the switch
        at_start = False
        while not self.stop.is_set():
            own = link.wait_state(0.5)
            if own is not None:
                at_start = float(np.linalg.norm(own.pos_enu_m - self._start_enu_m)) < 0.3
                if own.t_s >= self.opts.mission_start_s - lead_s:
                    return at_start
            elif not link.vehicle_alive():
                return False
        return at_start

    def _loop(self, link: MavlinkVehicleLink, bus: ZenohNeighbourBus) -> int:
        o = self.opts
        while not self.stop.is_set():
            raw = link.wait_state(0.5)
            if raw is None:
                if not link.vehicle_alive():
                    self.err(f"agent {o.vehicle_id}: vehicle lost (no heartbeat)")
                    return EXIT_VEHICLE
                continue
            own = self.begin_step(link, bus, raw)
            if own is None:
                continue
            if o.lockstep and self.rule_ids:
                if not self._wait_step(bus, own):
                    self.misses += 1
            if self.finish_step(link, bus, own):
                break
        self.report_done(link)
        return self.end_status()

    def begin_step(
        self, link: MavlinkVehicleLink, bus: ZenohNeighbourBus, raw: OwnState
    ) -> OwnState | None:
        """A new own state: count gaps, publish it; before the mission, hover (None: no step)."""
        own = self._mission_state(raw)
        self._count_own_missed(raw.t_s)
        self.clock.t_s = own.t_s
        bus.publish(
            NeighbourState(self.opts.vehicle_id, own.t_s, own.pos_enu_m, own.vel_enu_m_s, own.seq)
        )
        if raw.t_s < self.opts.mission_start_s:
            # Offboard taken just before t = 0: hover in place until the mission starts (the
            # MPC would already chase the moving reference), nothing recorded.
            link.send_setpoint(replace(self._hover, t_s=own.t_s, answers_seq=own.seq))
            return None
        return own

    def finish_step(self, link: MavlinkVehicleLink, bus: ZenohNeighbourBus, own: OwnState) -> bool:
        """Solve and answer the step (neighbours: lockstep's of this step, else the latest);
        record it; whether the mission is over."""
        o = self.opts
        if link.in_offboard() is False:
            # The vehicle left the mode we fly in without our asking: its failsafe (our setpoints
            # stalled) or a pilot or GCS took over. Never fight that by re-engaging: stop
            # commanding, say so, and leave the vehicle in the mode it chose.
            st = link.status()
            self.left_offboard = True
            self.err(
                f"agent {o.vehicle_id}: the vehicle left offboard at t = {own.t_s:.2f} s "
                f"(custom_mode 0x{st.custom_mode:08x}); not re-engaging, stopping"
            )
            return True
        nbs = bus.neighbours_at(own.seq) if o.lockstep else bus.neighbours()
        sp, rep = self.agent.step(own, nbs)
        link.send_setpoint(sp)
        self.steps += 1
        if rep.stale:
            self.stale_steps += 1
        self.last_rep = rep
        if self.writer is not None:
            self.writer.write(o.vehicle_id, rep)
        if own.t_s >= self._next_status:
            self._next_status = own.t_s + o.status_period_s
            extra: dict[str, object] = {
                "stale": list(rep.stale),
                "misses": self.misses,
                "stale_steps": self.stale_steps,
                "own_missed": self.own_missed,
            }
            self.out(_status_line(o.vehicle_id, rep, "offboard", extra))
        return own.t_s >= o.scenario.duration_s - 1e-9

    def end_status(self) -> int:
        """The exit status of a flight that ended by itself: done, or the vehicle left us."""
        return EXIT_LEFT_OFFBOARD if self.left_offboard else EXIT_OK

    def report_done(self, link: MavlinkVehicleLink) -> None:
        """The ``done`` line (steps, misses, latency), if any step was flown."""
        if self.last_rep is None:
            return
        stats = link.latency_stats()
        self.out(json.dumps({"vehicle": self.opts.vehicle_id, "done": True, "steps": self.steps,
                             "misses": self.misses, "stale_steps": self.stale_steps,
                             "own_missed": self.own_missed, "latency_ms": stats}))  # fmt: skip

    def _wait_step(self, bus: ZenohNeighbourBus, own: OwnState) -> bool:
        """Lockstep: every rule neighbour's state of this step; re-publish meanwhile (a put made
        before a neighbour's subscription was routed is lost; a repeat is dropped as duplicate)."""
        deadline = time.monotonic() + self.opts.step_timeout_s
        while not self.stop.is_set():
            if bus.wait_for_step(own.seq, self.rule_ids, 0.1):
                return True
            if time.monotonic() >= deadline:
                log.warning("step %d: neighbours late, solving with their last states", own.seq)
                return False
            bus.publish(
                NeighbourState(
                    self.opts.vehicle_id, own.t_s, own.pos_enu_m, own.vel_enu_m_s, own.seq
                )
            )
        return False


_OUTPUT_LOCK = threading.Lock()


def _write_line(stream: TextIO, line: str) -> None:
    with _OUTPUT_LOCK:
        stream.write(line + "\n")
        stream.flush()


def _watch_parent(stop: threading.Event) -> None:
    """A launcher killed with SIGKILL cannot stop its children: they notice being re-parented."""
    parent = os.getppid()
    while not stop.wait(0.5):
        if os.getppid() != parent:
            log.warning("launcher gone: handing the vehicle back")
            stop.set()


def run_agent(opts: AgentOptions) -> int:
    proc = AgentProcess(opts)

    def _stop(signum: int, _frame: object) -> None:
        proc.stop.set()

    signal.signal(signal.SIGINT, _stop)
    signal.signal(signal.SIGTERM, _stop)
    if opts.exit_with_parent:
        threading.Thread(target=_watch_parent, args=(proc.stop,), daemon=True).start()
    return proc.run()


def instance_port(vehicle_index: int, base: int = 14540) -> int:
    """PX4's multi-vehicle SITL layout: instance i's API stream goes to base + i."""
    if not 0 <= vehicle_index <= 65535 - base:
        raise ValueError(f"instance {vehicle_index} gives no valid port from base {base}")
    return base + vehicle_index


__all__ = ["AgentOptions", "AgentProcess", "instance_port", "run_agent"]
