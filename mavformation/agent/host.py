"""`mavformation agent --vehicle-ids 1,2,3`: several vehicles' agents in one process
(docs/agent_host.md). `mavformation agent --vehicle-id N` is a host of one.

Each hosted agent is its own mission (mavformation/agent/mission.py) with its own MAVLink link, bus,
telemetry CSV, status/``done``/``bus`` lines and exit status. What the host shares:

- one Zenoh session (default): each agent's bus declares its own publisher and liveliness
  token on it. The host holds the one state subscriber (remote origin) and decodes each sample
  once for all its buses (``wire.decode_keyed``, then each bus's ``receive_state``; a sample
  that does not decode goes to each bus's ``receive_sample``, which counts it). Zenoh does not
  route a session's puts to its own remote-only subscribers, so each bus's ``on_publish``
  hands the put to the host, which decodes it once for the co-hosted buses the same way. With
  Zenoh faults, each bus keeps its own subscriber and ``deliver`` (faults are per receiver).
  With one Zenoh config per agent (the secured mode's per-agent certificates), every agent
  keeps a session of its own.
- one flight loop (``drive="loop"``, mavformation/agent/mission_driver.py) serving every agent;
  ``drive="threads"``: one loop per agent, each in a thread of its own.
Exit status: the highest of its agents' (mission_protocol.py), 1 if its shared session failed.
"""

from __future__ import annotations

import signal
import sys
import threading

import zenoh

from mavformation.adapters.mavlink.session import LinkError
from mavformation.adapters.zenoh import wire
from mavformation.adapters.zenoh.bus import ZenohNeighbourBus
from mavformation.adapters.zenoh.config import BusError, close_session, open_session
from mavformation.agent.mission_driver import MissionDriver, Slot, read_starts, watch_parent
from mavformation.agent.mission_protocol import EXIT_HOST, EXIT_VEHICLE
from mavformation.agent.options import AgentOptions, HostOptions
from mavformation.agent.ports import MissionBus, NeighbourState
from mavformation.agent.process import build_mission, open_bus, write_line


def _say(stream: str, line: str) -> None:
    write_line(sys.stdout if stream == "out" else sys.stderr, line)


class AgentHost:
    def __init__(self, opts: HostOptions) -> None:
        if not opts.agents:
            raise ValueError("a host needs at least one agent")
        self.opts = opts
        self.session: zenoh.Session | None = None
        self.siblings: list[ZenohNeighbourBus] = []  # the buses on the shared session
        self._subscriber: zenoh.Subscriber[None] | None = None  # the host's (fan_out)
        # One decode per state for all buses, unless a bus filters its samples through faults.
        self.fan_out = opts.shared_session and not any(
            a.zenoh_faults is not None and a.zenoh_faults.active for a in opts.agents
        )
        self._lock = threading.Lock()
        n = 1 if opts.drive == "loop" else len(opts.agents)
        self.drivers = [MissionDriver() for _ in range(n)]

    def request_stop(self) -> None:
        for d in self.drivers:
            d.request_stop()

    def run(self) -> int:
        if self.opts.shared_session:
            try:
                self.session = open_session(self.opts.agents[0].zenoh)
                if self.fan_out:
                    self._subscriber = self.session.declare_subscriber(
                        wire.state_wildcard(self.opts.agents[0].swarm), self._on_sample,
                        allowed_origin=zenoh.Locality.REMOTE,
                    )  # fmt: skip
            except (BusError, zenoh.ZError) as exc:
                _say("err", f"agent host: {exc}")
                return EXIT_HOST
        rcs: list[int] = []
        try:
            for i, a in enumerate(self.opts.agents):
                driver = self.drivers[i % len(self.drivers)]
                try:
                    driver.add(self._slot(a, driver))
                except LinkError as exc:  # the API port cannot be bound
                    _say("err", f"agent {a.vehicle_id}: {exc}")
                    rcs.append(EXIT_VEHICLE)
            if any(a.start_from_stdin for a in self.opts.agents):
                read_starts(self.drivers)  # t = 0 from the launcher (launch/start.py)
            rcs += self._drive()
        finally:
            session, self.session = self.session, None
            if session is not None:
                close_session(session)
        return max(rcs)

    def _drive(self) -> list[int]:
        """Driver 0 in this thread (it stays responsive to signals), the others in their own."""
        out: dict[int, list[int]] = {}

        def run(i: int) -> None:
            out[i] = self.drivers[i].run()

        threads = [threading.Thread(target=run, args=(i,), name=f"agent-loop-{i}")
                   for i in range(1, len(self.drivers))]  # fmt: skip
        for t in threads:
            t.start()
        run(0)
        for t in threads:
            t.join()
        return [rc for i in range(len(self.drivers)) for rc in out.get(i, [EXIT_HOST])]

    def _slot(self, a: AgentOptions, driver: MissionDriver) -> Slot:
        slots: list[Slot] = []  # this agent's, once built
        # A host's loop polls only the missions that something arrived for (its vehicle's state,
        # its bus while the mission waits on it, a posted event) or that are due: polling all K
        # on every one of the K states of a period was K^2 polls.
        mission = build_mission(a, lambda: driver.nudge(slots[0]) if slots else driver.wake.set(),
                                self.opts.retry_connect)  # fmt: skip
        shared = self.session is not None

        def on_change() -> None:  # a neighbour's state or token: wake only if it matters now
            if mission.waits_on_bus:
                driver.nudge(slots[0]) if slots else driver.wake.set()

        def make_bus() -> MissionBus:
            bus = open_bus(a, mission.clock, on_change, self.session,
                           self._hand_over if shared else None, not self.fan_out)  # fmt: skip
            if shared:
                with self._lock:
                    self.siblings.append(bus)
            return bus

        def close_bus(bus: MissionBus) -> None:
            with self._lock:
                self.siblings[:] = [b for b in self.siblings if b is not bus]
            bus.close()

        path = None if a.out_dir is None else a.out_dir / f"agent_{a.vehicle_id}.csv"
        slot = Slot(mission, make_bus, _say, path, close_bus, nudged=False)
        slots.append(slot)
        if a.view_url is not None:
            from mavformation.view.live import agent_view

            slot.view = view = agent_view(a, mission)
            slot.close_view = view.close
        return slot

    def _hand_over(self, key: str, payload: bytes) -> None:
        """A co-hosted bus put a state: deliver it to the others on the shared session."""
        with self._lock:
            buses = tuple(b for b in self.siblings if b.own_key != key)
        if not self.fan_out:
            for bus in buses:
                bus.deliver(key, payload)
            return
        got = wire.decode_keyed(key, payload, self.opts.agents[0].swarm)
        for bus in buses:
            if isinstance(got, tuple):
                bus.deliver(key, payload)  # its own path counts the drop
            else:
                bus.receive_state(got)

    def _on_sample(self, sample: zenoh.Sample) -> None:
        """The host's state subscriber (fan_out): one decode, every bus's receive path."""
        with self._lock:
            buses = tuple(self.siblings)
        got: NeighbourState | tuple[str, str] | None = None
        try:
            if sample.kind == zenoh.SampleKind.PUT:
                got = wire.decode_keyed(str(sample.key_expr), sample.payload.to_bytes(),
                                        self.opts.agents[0].swarm)  # fmt: skip
        except Exception:  # never into zenoh's thread: each bus's own path logs and counts
            got = None
        for bus in buses:
            if got is None or isinstance(got, tuple):
                bus.receive_sample(sample)
            else:
                bus.receive_state(got)


def run_host(opts: HostOptions) -> int:
    host = AgentHost(opts)

    def _stop(signum: int, _frame: object) -> None:
        host.request_stop()

    signal.signal(signal.SIGINT, _stop)
    signal.signal(signal.SIGTERM, _stop)
    if opts.exit_with_parent:
        watch_parent(host.request_stop)
    return host.run()


__all__ = ["AgentHost", "HostOptions", "run_host"]
