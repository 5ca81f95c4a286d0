"""`mavformation agent --vehicle-ids 1,2,3`: several vehicles' agents in one process (issue 6).

Each hosted agent is the same mission (mavformation/mission.py) as `mavformation agent
--vehicle-id N`, which is a host of one: its own MAVLink link (socket, port, signing, receive
thread) to its own vehicle, its own bus, telemetry CSV, status and ``done``/``bus`` lines, exit
status. What the host shares:

- one Zenoh session (default): every agent's bus declares its own publisher, subscriber and
  liveliness token on it, so each still puts only on its own key and appears/departs on its own
  token; zenoh does not route a session's puts back to its own (remote-only) subscribers, so each
  bus's ``on_publish`` hands the put to its co-hosted buses' ``deliver`` (the same receive path).
  With one Zenoh config per agent (``--zenoh-config`` repeated: the secured mode's per-agent
  certificates), every agent keeps a session of its own instead.
- one flight loop (``drive="loop"``, the default; mavformation/mission_driver.py) serving every
  agent, woken by the links' and buses' callbacks; what blocks (connect, takeoff, offboard,
  hand-back, close) runs in a thread each. ``drive="threads"``: one such loop per agent, each in
  a thread of its own (measured against the loop: docs/agent_host.md).

Exit status of the host: the highest of its agents' (mission.py), 1 if its shared Zenoh session
could not open.
"""

from __future__ import annotations

import logging
import signal
import sys
import threading
from dataclasses import dataclass
from typing import Literal

import zenoh

from mavformation.adapters.mavlink_session import LinkError
from mavformation.adapters.zenoh_bus import BusError, ZenohNeighbourBus, zenoh_error_text
from mavformation.agent_process import AgentOptions, build_mission, open_bus, write_line
from mavformation.mission_driver import MissionDriver, Slot, watch_parent
from mavformation.mission_protocol import EXIT_HOST, EXIT_VEHICLE
from mavformation.ports import MissionBus

log = logging.getLogger("mavformation.agent_host")

SESSION_CLOSE_S = 3.0


@dataclass(frozen=True)
class HostOptions:
    agents: tuple[AgentOptions, ...]
    shared_session: bool = True  # one Zenoh session for all (agents[0].zenoh), else one each
    drive: Literal["loop", "threads"] = "loop"
    exit_with_parent: bool = False
    # Retry a handshake that fails within the connect timeout: a host's agents shake hands
    # together, and on a loaded machine one step (a 3 s parameter read) can time out while the
    # vehicle is merely slow (measured: 20 vehicles, 4 hosts, every agent of two hosts).
    retry_connect: bool = True


def _say(stream: str, line: str) -> None:
    write_line(sys.stdout if stream == "out" else sys.stderr, line)


class AgentHost:
    def __init__(self, opts: HostOptions) -> None:
        if not opts.agents:
            raise ValueError("a host needs at least one agent")
        self.opts = opts
        self.session: zenoh.Session | None = None
        self.siblings: list[ZenohNeighbourBus] = []  # the buses on the shared session
        self._lock = threading.Lock()
        n = 1 if opts.drive == "loop" else len(opts.agents)
        self.drivers = [MissionDriver() for _ in range(n)]

    def request_stop(self) -> None:
        for d in self.drivers:
            d.request_stop()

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
        rcs: list[int] = []
        try:
            for i, a in enumerate(self.opts.agents):
                driver = self.drivers[i % len(self.drivers)]
                try:
                    driver.add(self._slot(a, driver))
                except LinkError as exc:  # the API port cannot be bound
                    _say("err", f"agent {a.vehicle_id}: {exc}")
                    rcs.append(EXIT_VEHICLE)
            rcs += self._drive()
        finally:
            self._close_session()
        return max(rcs)

    def _drive(self) -> list[int]:
        if len(self.drivers) == 1:
            return self.drivers[0].run()
        out: dict[int, list[int]] = {}

        def one(i: int) -> None:
            out[i] = self.drivers[i].run()

        threads = [threading.Thread(target=one, args=(i,), name=f"agent-loop-{i}")
                   for i in range(len(self.drivers))]  # fmt: skip
        for t in threads:
            t.start()
        for t in threads:
            while t.is_alive():
                t.join(0.2)  # the main thread stays responsive to signals
        return [rc for i in range(len(threads)) for rc in out.get(i, [EXIT_HOST])]

    def _slot(self, a: AgentOptions, driver: MissionDriver) -> Slot:
        mission = build_mission(a, driver.wake.set, self.opts.retry_connect)
        shared = self.session is not None

        def make_bus() -> MissionBus:
            bus = open_bus(a, mission.clock, driver.wake.set, self.session,
                           self._hand_over if shared else None)  # fmt: skip
            if shared:
                with self._lock:
                    self.siblings.append(bus)
            return bus

        def close_bus(bus: MissionBus) -> None:
            with self._lock:
                self.siblings[:] = [b for b in self.siblings if b is not bus]
            bus.close()

        path = None if a.out_dir is None else a.out_dir / f"agent_{a.vehicle_id}.csv"
        return Slot(mission, make_bus, _say, path, close_bus)

    def _hand_over(self, key: str, payload: bytes) -> None:
        """A co-hosted bus put a state: deliver it to the others on the shared session."""
        with self._lock:
            buses = tuple(self.siblings)
        for bus in buses:
            if key != bus.own_key:
                bus.deliver(key, payload)

    def _close_session(self) -> None:
        session, self.session = self.session, None
        if session is None:
            return
        worker = threading.Thread(target=session.close, name="zenoh-host-close", daemon=True)
        worker.start()
        worker.join(SESSION_CLOSE_S)
        if worker.is_alive():
            log.warning("the host's zenoh session did not close within %.1f s", SESSION_CLOSE_S)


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
