"""Drives missions (mavformation/agent/mission.py) on their ports: one loop for one agent or many.

``MissionDriver.run`` polls every slot's mission, carries out its actions and sleeps on one
event until the next is due. The event is set by the links' ``on_state`` and the buses'
``on_change`` callbacks (a new own state, a neighbour's state, a liveliness change), by the
completion of an operation and by ``request_stop``. Operations that block (connect, open the bus,
takeoff, clock sync, offboard + arm, hand-back, close) run in a thread each (``spawn``), so the
loop keeps serving the other slots. A single-agent process is a driver with one slot.

Tests pass ``spawn`` (run inline), ``clock`` and ``wait`` (advance a simulated world) and fly
whole missions on the fakes of mavformation/agent/fakes.py in simulated time.
"""

from __future__ import annotations

import logging
import os
import sys
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal, TextIO

from mavformation.agent.control import StepReport
from mavformation.agent.legs_notice import announce_leg
from mavformation.agent.mission import Mission
from mavformation.agent.mission_protocol import (
    ALIVE_CHECK_S,
    EXIT_HOST,
    BusOpened,
    Close,
    CloseTelemetry,
    Event,
    Op,
    OpDone,
    OpenTelemetry,
    Record,
    Run,
    Say,
    StartGiven,
    Stop,
)
from mavformation.agent.ports import (
    AttitudeThrustSetpoint,
    MissionBus,
    MissionLink,
    NeighbourBusError,
    VehicleLinkError,
)
from mavformation.launch.start import parse_mission_start
from mavformation.scenario.telemetry import TelemetryWriter

log = logging.getLogger("mavformation.agent")

Stream = Literal["out", "err"]


def _close_bus(bus: MissionBus) -> None:
    bus.close()


@dataclass
class Slot:
    """One mission and what it runs on."""

    mission: Mission
    open_bus: Callable[[], MissionBus]  # the OPEN_BUS operation
    write_line: Callable[[Stream, str], None]
    telemetry_path: Path | None = None
    close_bus: Callable[[MissionBus], None] = _close_bus
    rc: int | None = None
    inbox: list[Event] = field(default_factory=list)
    wake_at_s: float = 0.0
    writer: TelemetryWriter | None = None
    view: Callable[[StepReport], None] | None = None  # mavformation/view/live.py (never blocks)
    close_view: Callable[[], None] | None = None
    leg_shown: int = 0  # the formation leg last announced (agent/legs_notice.py)
    # None: polled on every wake of the loop. A bool: its wake sources call MissionDriver.nudge
    # (an agent host's), and it is polled only when nudged, posted to, or due (wake_at_s).
    nudged: bool | None = None

    @property
    def link(self) -> MissionLink:
        return self.mission.link


def spawn_thread(name: str, fn: Callable[[], None]) -> threading.Thread:
    t = threading.Thread(target=fn, name=name)
    t.start()
    return t


def spawn_inline(name: str, fn: Callable[[], None]) -> None:
    fn()


class MissionDriver:
    def __init__(
        self,
        slots: Sequence[Slot] = (),
        *,
        clock: Callable[[], float] = time.monotonic,
        spawn: Callable[[str, Callable[[], None]], object] = spawn_thread,
        wait: Callable[[float], None] | None = None,
    ) -> None:
        self.slots = list(slots)
        self.wake = threading.Event()
        self._clock = clock
        self._spawn = spawn
        self._wait = wait if wait is not None else self._wait_wake
        self._lock = threading.Lock()
        self._workers: list[threading.Thread] = []

    def add(self, slot: Slot) -> None:
        self.slots.append(slot)

    def post(self, slot: Slot, event: Event) -> None:
        """Hand ``event`` to the slot's mission (any thread) and wake the loop."""
        with self._lock:
            slot.inbox.append(event)
        self.wake.set()

    def nudge(self, slot: Slot) -> None:
        """Something ``slot``'s mission waits on arrived (any thread): poll it, wake the loop."""
        slot.nudged = True
        self.wake.set()

    def request_stop(self) -> None:
        for s in self.slots:
            self.post(s, Stop())

    def run(self) -> list[int]:
        """Until every mission has exited (and its hand-back and close are done): exit codes."""
        live = list(self.slots)
        turn = 0
        while live:
            turn = (turn + 1) % len(live)  # who goes first: in turn
            now = self._clock()
            for s in live[turn:] + live[:turn]:
                if s.nudged is None or s.nudged or s.inbox or now >= s.wake_at_s:
                    if s.nudged:
                        s.nudged = False  # before the poll: a nudge during it is kept
                    self._poll(s)
            live = [s for s in live if s.rc is None]
            with self._lock:
                ready = any(s.inbox for s in live)
            if live and not ready:
                due = min(s.wake_at_s for s in live) - self._clock()
                self._wait(max(0.0, min(due, ALIVE_CHECK_S)))
        for t in self._workers:
            while t.is_alive():
                t.join(0.2)  # the main thread stays responsive to signals
        return [EXIT_HOST if s.rc is None else s.rc for s in self.slots]

    # --- internals ----------------------------------------------------------------------------

    def _wait_wake(self, timeout_s: float) -> None:
        self.wake.wait(timeout_s)
        self.wake.clear()

    def _poll(self, s: Slot) -> None:
        with self._lock:
            events, s.inbox = s.inbox, []
        m = s.mission
        try:
            res = m.poll(self._clock(), events)
        except Exception:
            log.exception("agent %d: mission failed", m.cfg.vehicle_id)
            s.rc = EXIT_HOST
            self._close(s)
            return
        for a in res.actions:
            try:
                self._act(s, a)
            except Exception:  # an output that failed must not stop the hand-back
                log.exception("agent %d: %s failed", m.cfg.vehicle_id, type(a).__name__)
        s.wake_at_s = res.wake_at_s
        if res.exit_code is not None:
            s.rc = res.exit_code

    def _act(self, s: Slot, a: object) -> None:
        vid = s.mission.cfg.vehicle_id
        if isinstance(a, Say):
            s.write_line(a.stream, a.line)
        elif isinstance(a, Record):
            say = lambda line: s.write_line("out", line)  # noqa: E731
            s.leg_shown = announce_leg(s.mission.agent, s.leg_shown, a, s.link, say)
            if s.writer is not None:
                s.writer.write(vid, a.report)
            if s.view is not None:
                s.view(a.report)
        elif isinstance(a, OpenTelemetry):
            if s.telemetry_path is not None:
                s.telemetry_path.parent.mkdir(parents=True, exist_ok=True)
                s.writer = TelemetryWriter(s.telemetry_path, flush_every=50)
        elif isinstance(a, CloseTelemetry):
            if s.writer is not None:
                s.writer.close()
            if s.close_view is not None:
                s.close_view()
        elif isinstance(a, Close):
            self._close(s)
        elif isinstance(a, Run):
            self._start(s, a)
        else:
            raise TypeError(f"unknown action {a!r}")

    def _start(self, s: Slot, run: Run) -> None:
        def job() -> None:
            try:
                result = self._operate(s, run)
            except (VehicleLinkError, NeighbourBusError) as exc:
                self.post(s, OpDone(run.op, str(exc) or type(exc).__name__))
            except Exception as exc:
                log.exception("agent %d: %s failed", s.mission.cfg.vehicle_id, run.op.value)
                self.post(s, OpDone(run.op, f"{type(exc).__name__}: {exc}"))
            else:
                self.post(s, OpDone(run.op, result=result))

        self._track(self._spawn(f"agent-{run.op.value}-{s.mission.cfg.vehicle_id}", job))

    def _operate(self, s: Slot, run: Run) -> object:
        link, op, arg = s.link, run.op, run.arg
        if op is Op.CONNECT:
            assert isinstance(arg, float)
            return link.connect(arg)
        elif op is Op.OPEN_BUS:
            self.post(s, BusOpened(s.open_bus()))
        elif op is Op.TAKEOFF:
            assert isinstance(arg, float)
            link.takeoff(arg)
        elif op is Op.ENGAGE:
            assert isinstance(arg, AttitudeThrustSetpoint)
            link.start_offboard(arg)
            link.arm(arg)
        elif op is Op.SYNC_CLOCK:
            assert isinstance(arg, float)
            return link.sync_clock(arg)
        elif op is Op.HAND_BACK:
            (link.land if arg == "land" else link.hold)()
        return None

    def _close(self, s: Slot) -> None:
        """Close link and bus in a thread of their own: the loop keeps serving the others."""
        bus = s.mission.bus

        def close() -> None:
            try:
                s.link.close()
                if bus is not None:
                    s.close_bus(bus)
            except Exception:
                log.exception("agent %d: close failed", s.mission.cfg.vehicle_id)

        self._track(self._spawn(f"agent-close-{s.mission.cfg.vehicle_id}", close))

    def _track(self, worker: object) -> None:
        if isinstance(worker, threading.Thread):
            self._workers.append(worker)


def read_starts(drivers: Sequence[MissionDriver], stream: TextIO | None = None) -> threading.Thread:
    """t = 0 from the launcher (--start-from-stdin, launch/start.py): each ``{"mission_start_s":
    T}`` line on ``stream`` (stdin) goes to every slot's mission as StartGiven (a daemon thread)."""
    src = sys.stdin if stream is None else stream

    def read() -> None:
        for line in src:
            t0 = parse_mission_start(line)
            if t0 is None:
                if line.strip():
                    log.warning("stdin: not a mission start: %r", line.strip()[:80])
                continue
            for d in drivers:
                for s in d.slots:
                    d.post(s, StartGiven(t0))

    t = threading.Thread(target=read, name="start-from-stdin", daemon=True)
    t.start()
    return t


def watch_parent(on_gone: Callable[[], None], period_s: float = 0.5) -> threading.Thread:
    """A launcher killed with SIGKILL cannot stop its children: they notice being re-parented
    and call ``on_gone`` once (a daemon thread)."""
    parent = os.getppid()

    def watch() -> None:
        while os.getppid() == parent:
            time.sleep(period_s)
        log.warning("launcher gone: handing the vehicle back")
        on_gone()

    t = threading.Thread(target=watch, name="watch-parent", daemon=True)
    t.start()
    return t


__all__ = ["MissionDriver", "Slot", "read_starts", "spawn_inline", "spawn_thread", "watch_parent"]
