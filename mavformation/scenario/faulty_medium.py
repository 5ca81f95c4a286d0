"""The offline runner's neighbour medium through a faulty network (mavformation.launch.faults): the
same loss and jitter that ``--zenoh-loss`` / ``--zenoh-jitter-ms`` put on the real Zenoh bus,
on the simulated clock, so that a sweep can fly them by the thousand.

Each receiver has its own seeded injector (a Zenoh subscriber loses packets on its own link).
A state published at mission time t with a drawn delay d is delivered to the receiver's view at
the first step whose time is >= t + d; a state older than one already delivered from the same
sender is dropped, as the Zenoh bus drops out-of-order states. Delay 0 delivers in the step it
was published, as the fault-free medium does.
"""

from __future__ import annotations

import heapq
from collections.abc import Callable, Mapping

from mavformation.agent.ports import NeighbourState
from mavformation.launch.faults import FaultInjector, FaultSpec

EPS_S = 1e-9


class FaultyMediumBus:
    """One vehicle's NeighbourBus onto the shared medium dict, through a FaultSpec."""

    def __init__(
        self,
        own_id: int,
        medium: dict[int, NeighbourState],
        spec: FaultSpec,
        seed: int,
        now_s: Callable[[], float],
    ) -> None:
        self._own_id = own_id
        self._medium = medium
        self._injector = FaultInjector(spec, seed)
        self._now_s = now_s
        self._queued_seq: dict[int, int] = {}  # newest seq of each sender put in flight
        self._in_flight: list[tuple[float, int, int, NeighbourState]] = []
        self._view: dict[int, NeighbourState] = {}

    def publish(self, state: NeighbourState) -> None:
        self._medium[state.vehicle_id] = state

    def neighbours(self) -> Mapping[int, NeighbourState]:
        now = self._now_s()
        for vid, st in self._medium.items():
            if vid == self._own_id or st.seq <= self._queued_seq.get(vid, -1):
                continue
            self._queued_seq[vid] = st.seq
            for copy in self._injector.decide(66):  # the state payload's size (docs/zenoh.md)
                heapq.heappush(self._in_flight, (st.t_s + copy.delay_s, st.seq, vid, st))
        while self._in_flight and self._in_flight[0][0] <= now + EPS_S:
            _, seq, vid, st = heapq.heappop(self._in_flight)
            old = self._view.get(vid)
            if old is None or seq > old.seq:
                self._view[vid] = st
        return self._view

    def counters(self) -> dict[str, int]:
        return self._injector.counters()

    def close(self) -> None:
        pass
