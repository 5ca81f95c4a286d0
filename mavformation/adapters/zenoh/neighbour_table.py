"""What a neighbour bus knows of its neighbours, and the policy that keeps it (pure; the bus
holds its lock around every call). Policy (docs/zenoh.md): a neighbour, once heard from, stays
until ``forget(id)``; a stale or departed one keeps its last known state, so the agent keeps
avoiding its last known position; one that comes back after departing (a restart) may start its
sequence numbers over."""

from __future__ import annotations

from collections import deque
from collections.abc import Iterable

from mavformation.agent.ports import NeighbourState

HISTORY = 256  # states kept per neighbour (5 s at 50 Hz), for lockstep's same-step lookups


class NeighbourTable:
    """Latest and recent states per neighbour, liveliness, and when each state was accepted."""

    def __init__(self) -> None:
        self.states: dict[int, NeighbourState] = {}
        self._history: dict[int, deque[NeighbourState]] = {}
        self._rx_time_s: dict[int, float] = {}  # our clock when the latest state was accepted
        self.present: set[int] = set()
        self.departed: set[int] = set()
        self._rejoined: set[int] = set()  # came back after departing: seq may restart

    def accept(self, state: NeighbourState, rx_time_s: float) -> NeighbourState | None:
        """Keep ``state`` (None), or refuse it as out of order: the accepted state it does not
        follow is returned (seq <= its seq, unless the sender has rejoined)."""
        vid = state.vehicle_id
        last = self.states.get(vid)
        if last is not None and state.seq <= last.seq and vid not in self._rejoined:
            return last
        self.states[vid] = state
        self._history.setdefault(vid, deque(maxlen=HISTORY)).append(state)
        self._rx_time_s[vid] = rx_time_s
        self._rejoined.discard(vid)
        return None

    def at_step(self, seq: int) -> dict[int, NeighbourState]:
        """Every neighbour's state of step ``seq``, else its newest older one, else its newest:
        a neighbour running ahead is seen where it was at that step."""
        out: dict[int, NeighbourState] = {}
        for vid, latest in self.states.items():
            best = None
            for st in reversed(self._history.get(vid, ())):
                if st.seq <= seq:
                    best = st
                    break
            out[vid] = best if best is not None else latest
        return out

    def stale(self, now_s: float, limit_s: float) -> set[int]:
        """Neighbours whose measurement time t_s or acceptance time is more than ``limit_s``
        before ``now_s`` (so a sender clock running ahead cannot hide a silent sender)."""
        return {
            vid
            for vid, st in self.states.items()
            if now_s - st.t_s > limit_s or now_s - self._rx_time_s[vid] > limit_s
        }

    def has_step(self, seq: int, wanted: Iterable[int]) -> bool:
        return all(v in self.states and self.states[v].seq >= seq for v in wanted)

    def token_alive(self, vid: int) -> None:
        self.present.add(vid)
        if vid in self.departed:  # back (restart): its next state is accepted whatever its seq
            self.departed.discard(vid)
            self._rejoined.add(vid)

    def token_gone(self, vid: int) -> None:
        self.present.discard(vid)
        self.departed.add(vid)

    def forget(self, vid: int) -> None:
        """Drop everything known about a neighbour (the only way a state leaves the table)."""
        self.states.pop(vid, None)
        self._rx_time_s.pop(vid, None)
        self.departed.discard(vid)
        self._rejoined.discard(vid)
