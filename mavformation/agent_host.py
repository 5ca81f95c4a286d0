"""`mavformation agent --vehicle-ids 1,2,3`: several vehicles' agents in one process (issue 6).

Each hosted agent is the same ``AgentProcess`` as `mavformation agent --vehicle-id N`: its own
MAVLink link (socket, port, signing, receive thread) to its own vehicle, its own bus, telemetry
CSV, status and ``done``/``bus`` lines, exit status. What the host shares:

- one Zenoh session (default): every agent's bus declares its own publisher, subscriber and
  liveliness token on it, so each still puts only on its own key and appears/departs on its own
  token; zenoh does not route a session's puts back to its own (remote-only) subscribers, so the
  host hands each put to its co-hosted buses itself (``ZenohNeighbourBus.deliver``, the same
  receive path). With one Zenoh config per agent (``--zenoh-config`` repeated: the secured mode's
  per-agent certificates), every agent keeps a session of its own instead.
- one flight loop (``drive="loop"``, the default): set-up (connect, wait for neighbours, offboard,
  arm) runs in one thread per agent, as it is mostly waiting; once flying, one thread serves all
  agents: it sleeps until any link has a new LOCAL_POSITION_NED (or, in lockstep, any bus a new
  state), then runs each ready agent's step. A lockstep agent waiting for its neighbours' state
  of the step is parked, not blocking the others. ``drive="threads"`` runs each agent's blocking
  loop in a thread of its own instead (measured against the loop: docs/agent_host.md).

Exit status of the host: the highest of its agents' (0 done, 2 configuration, 3 vehicle lost or
refused, 4 neighbours never appeared).
"""

from __future__ import annotations

import logging
import signal
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Literal

import zenoh

from mavformation import wire
from mavformation.adapters.mavlink_config import MavlinkLinkConfig
from mavformation.adapters.mavlink_link import MavlinkVehicleLink, VehicleInfo
from mavformation.adapters.mavlink_session import LinkError
from mavformation.adapters.zenoh_bus import BusError, ZenohNeighbourBus, zenoh_error_text
from mavformation.agent_process import (
    EXIT_OK,
    EXIT_VEHICLE,
    AgentOptions,
    AgentProcess,
    _watch_parent,
)
from mavformation.ports import NeighbourState, OwnState

log = logging.getLogger("mavformation.agent_host")

EXIT_HOST = 1  # the host itself failed (its shared Zenoh session did not open)
REPUBLISH_S = 0.1  # lockstep: re-publish a parked agent's state this often (as _wait_step)
ALIVE_CHECK_S = 0.5  # without a state for this long, check the vehicle's heartbeat (as _loop)
SESSION_CLOSE_S = 3.0


@dataclass(frozen=True)
class HostOptions:
    agents: tuple[AgentOptions, ...]
    shared_session: bool = True  # one Zenoh session for all (agents[0].zenoh), else one each
    drive: Literal["loop", "threads"] = "loop"
    exit_with_parent: bool = False


class _HostLink(MavlinkVehicleLink):
    """The agent's link, waking the host's loop whenever a LOCAL_POSITION_NED arrives.

    ``connect`` retries the handshake until its whole timeout is spent: a host's agents shake
    hands together, and on a loaded machine one step (a 3 s parameter read) can time out while
    the vehicle is merely slow (measured: 20 vehicles, 4 hosts, every agent of two hosts)."""

    def __init__(self, cfg: MavlinkLinkConfig, wake: threading.Event) -> None:
        self._host_wake = wake  # before the receive thread starts
        super().__init__(cfg)

    def connect(self, timeout_s: float = 10.0) -> VehicleInfo:
        deadline = time.monotonic() + timeout_s
        while True:
            try:
                return super().connect(max(0.5, deadline - time.monotonic()))
            except LinkError as exc:
                if deadline - time.monotonic() < 1.0:
                    raise
                log.warning("vehicle %s: %s; trying again", self.cfg.vehicle_sysid, exc)

    def _on_local_position(self, m: Any, now: float) -> None:
        super()._on_local_position(m, now)
        self._host_wake.set()


class _HostBus(ZenohNeighbourBus):
    """The agent's bus: hands its puts to the co-hosted buses of a shared session, and wakes
    the host's loop whenever it accepts (or drops) a state."""

    def __init__(
        self,
        proc: AgentProcess,
        wake: threading.Event,
        session: zenoh.Session | None,
        siblings: list[_HostBus],
    ) -> None:
        o = proc.opts
        self._host_wake = wake  # before the subscriber is declared
        self._siblings = siblings
        self._key = wire.state_key(o.swarm, o.vehicle_id)
        super().__init__(
            o.vehicle_id,
            o.swarm,
            o.zenoh,
            proc.clock,
            faults=o.zenoh_faults,
            fault_seed=o.fault_seed,
            session=session,
        )

    def publish(self, state: NeighbourState) -> None:
        super().publish(state)
        if self._siblings:
            payload = wire.encode_state(state)
            for bus in tuple(self._siblings):
                if bus is not self:
                    bus.deliver(self._key, payload)

    def _receive(self, key: str, payload: bytes) -> None:
        super()._receive(key, payload)
        self._host_wake.set()


@dataclass
class _Slot:
    """One hosted agent in the loop driver."""

    proc: AgentProcess
    link: MavlinkVehicleLink | None = None
    setup_result: ZenohNeighbourBus | int | None = None
    bus: ZenohNeighbourBus | None = None
    rc: int | None = None
    parked: OwnState | None = None  # lockstep: solved once the neighbours' states arrive
    deadline_s: float = 0.0
    republish_s: float = 0.0
    last_state_s: float = 0.0


class AgentHost:
    def __init__(self, opts: HostOptions) -> None:
        if not opts.agents:
            raise ValueError("a host needs at least one agent")
        self.opts = opts
        self.procs = [AgentProcess(a) for a in opts.agents]
        self.stop = threading.Event()
        self.wake = threading.Event()
        self.session: zenoh.Session | None = None
        self.siblings: list[_HostBus] = []  # the buses on the shared session
        self._lock = threading.Lock()

    def request_stop(self) -> None:
        self.stop.set()
        for p in self.procs:
            p.stop.set()
        self.wake.set()

    def run(self) -> int:
        if self.opts.shared_session:
            cfg = self.opts.agents[0].zenoh
            try:
                self.session = zenoh.open(cfg.to_zenoh_config())
            except (zenoh.ZError, BusError) as exc:
                where = f"listen={list(cfg.listen)}, connect={list(cfg.connect)}"
                text = zenoh_error_text(exc)
                print(f"agent host: cannot open the zenoh session ({where}): {text}",
                      file=sys.stderr)  # fmt: skip
                return EXIT_HOST
        try:
            rcs = self._run_threads() if self.opts.drive == "threads" else self._run_loop()
        finally:
            self._close_session()
        return max(rcs)

    # --- buses ---------------------------------------------------------------------------------

    def _bus_factory(self, proc: AgentProcess) -> Callable[[], ZenohNeighbourBus]:
        def make() -> ZenohNeighbourBus:
            shared = self.session is not None
            bus = _HostBus(proc, self.wake, self.session, self.siblings if shared else [])
            if shared:
                with self._lock:
                    self.siblings.append(bus)
            return bus

        return make

    def _forget_bus(self, proc: AgentProcess) -> None:
        with self._lock:
            self.siblings[:] = [b for b in self.siblings if b is not proc.bus]

    def _close_session(self) -> None:
        session = self.session
        if session is None:
            return
        self.session = None
        worker = threading.Thread(target=session.close, name="zenoh-host-close", daemon=True)
        worker.start()
        worker.join(SESSION_CLOSE_S)
        if worker.is_alive():
            log.warning("the host's zenoh session did not close within %.1f s", SESSION_CLOSE_S)

    # --- one thread per agent ------------------------------------------------------------------

    def _run_threads(self) -> list[int]:
        rcs: dict[int, int] = {}

        def one(i: int, proc: AgentProcess) -> None:
            try:
                rcs[i] = proc.run(lambda cfg: _HostLink(cfg, self.wake), self._bus_factory(proc))
            except (LinkError, BusError) as exc:
                proc.err(f"agent {proc.opts.vehicle_id}: {exc}")
                rcs[i] = EXIT_VEHICLE if isinstance(exc, LinkError) else EXIT_HOST
            finally:
                self._forget_bus(proc)

        threads = [
            threading.Thread(target=one, args=(i, p), name=f"agent-{p.opts.vehicle_id}")
            for i, p in enumerate(self.procs)
        ]
        for t in threads:
            t.start()
        for t in threads:
            while t.is_alive():
                t.join(0.2)  # the main thread stays responsive to signals
        return [rcs.get(i, EXIT_HOST) for i in range(len(self.procs))]

    # --- one loop for all agents ---------------------------------------------------------------

    def _run_loop(self) -> list[int]:
        slots = [_Slot(p) for p in self.procs]
        workers: list[threading.Thread] = []
        pending: list[_Slot] = []
        for s in slots:
            try:
                s.link = _HostLink(s.proc.link_config(), self.wake)
            except LinkError as exc:
                s.proc.err(f"agent {s.proc.opts.vehicle_id}: {exc}")
                s.rc = EXIT_VEHICLE
                continue
            pending.append(s)
            t = threading.Thread(
                target=self._setup, args=(s,), name=f"agent-setup-{s.proc.opts.vehicle_id}"
            )
            t.start()
            workers.append(t)
        flying: list[_Slot] = []
        turn = 0
        while pending or flying:
            self.wake.wait(self._timeout(flying))
            self.wake.clear()
            now = time.monotonic()
            for s in [s for s in pending if s.setup_result is not None]:
                pending.remove(s)
                if isinstance(s.setup_result, int):
                    s.rc = s.setup_result
                    workers.append(self._end(s))
                else:
                    s.bus, s.last_state_s = s.setup_result, now
                    flying.append(s)
            if self.stop.is_set():
                for s in flying:
                    assert s.link is not None
                    s.proc.report_done(s.link)
                    s.rc = EXIT_OK
                    workers.append(self._end(s))
                flying = []
                continue
            turn = (turn + 1) % max(len(flying), 1)  # who goes first: in turn
            for s in flying[turn:] + flying[:turn]:
                rc = self._serve(s, now)
                if rc is not None:
                    s.rc = rc
                    flying.remove(s)
                    workers.append(self._end(s))
        for t in workers:
            while t.is_alive():
                t.join(0.2)
        return [EXIT_HOST if s.rc is None else s.rc for s in slots]

    def _setup(self, s: _Slot) -> None:
        assert s.link is not None
        try:
            result: ZenohNeighbourBus | int = s.proc.setup(s.link, self._bus_factory(s.proc))
        except BusError as exc:
            s.proc.err(f"agent {s.proc.opts.vehicle_id}: {exc}")
            result = EXIT_HOST
        except Exception:
            log.exception("agent %d: set-up failed", s.proc.opts.vehicle_id)
            result = EXIT_HOST
        s.setup_result = result
        self.wake.set()

    def _end(self, s: _Slot) -> threading.Thread:
        """Hand back and close in a thread of its own: the loop keeps serving the others."""

        def teardown() -> None:
            assert s.link is not None
            self._forget_bus(s.proc)
            try:
                s.proc.teardown(s.link)
            except Exception:
                log.exception("agent %d: teardown failed", s.proc.opts.vehicle_id)

        t = threading.Thread(target=teardown, name=f"agent-end-{s.proc.opts.vehicle_id}")
        t.start()
        return t

    @staticmethod
    def _timeout(flying: list[_Slot]) -> float:
        timeout = ALIVE_CHECK_S
        now = time.monotonic()
        for s in flying:
            if s.parked is not None:
                timeout = min(timeout, s.republish_s - now, s.deadline_s - now)
        return max(timeout, 0.0)

    def _serve(self, s: _Slot, now: float) -> int | None:
        """One look at one agent: finish its parked step, or take its new state; an exit status
        once it is done."""
        p, link, bus = s.proc, s.link, s.bus
        assert link is not None and bus is not None
        o = p.opts
        if s.parked is not None:
            own = s.parked
            if not bus.wait_for_step(own.seq, p.rule_ids, 0.0):
                if now < s.deadline_s:
                    if now >= s.republish_s:
                        s.republish_s = now + REPUBLISH_S
                        bus.publish(
                            NeighbourState(
                                o.vehicle_id, own.t_s, own.pos_enu_m, own.vel_enu_m_s, own.seq
                            )
                        )
                    return None
                log.warning("step %d: neighbours late, solving with their last states", own.seq)
                p.misses += 1
            s.parked = None
            if p.finish_step(link, bus, own):
                p.report_done(link)
                return p.end_status()
        raw = link.latest_state()
        if raw is None:
            if now - s.last_state_s >= ALIVE_CHECK_S:
                s.last_state_s = now
                if not link.vehicle_alive():
                    p.err(f"agent {o.vehicle_id}: vehicle lost (no heartbeat)")
                    return EXIT_VEHICLE
            return None
        s.last_state_s = now
        own_state = p.begin_step(link, bus, raw)
        if own_state is None:
            return None
        if o.lockstep and p.rule_ids and not bus.wait_for_step(own_state.seq, p.rule_ids, 0.0):
            s.parked = own_state
            s.deadline_s, s.republish_s = now + o.step_timeout_s, now + REPUBLISH_S
            return None
        if p.finish_step(link, bus, own_state):
            p.report_done(link)
            return p.end_status()
        return None


def run_host(opts: HostOptions) -> int:
    host = AgentHost(opts)

    def _stop(signum: int, _frame: object) -> None:
        host.request_stop()

    signal.signal(signal.SIGINT, _stop)
    signal.signal(signal.SIGTERM, _stop)
    if opts.exit_with_parent:
        parent_gone = threading.Event()
        threading.Thread(target=_watch_parent, args=(parent_gone,), daemon=True).start()

        def relay() -> None:
            parent_gone.wait()
            host.request_stop()

        threading.Thread(target=relay, daemon=True).start()
    return host.run()


__all__ = ["AgentHost", "HostOptions", "run_host"]
