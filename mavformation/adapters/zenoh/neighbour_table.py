"""What a neighbour bus knows of its neighbours, and the policy that keeps it (pure; the bus
holds its lock around every call). Policy (docs/zenoh.md): a neighbour, once heard from, stays
until ``forget(id)``; a stale or departed one keeps its last known state, so the agent keeps
avoiding its last known position; one that comes back after departing (a restart) may start its
sequence numbers over."""

from __future__ import annotations

from collections import deque
from collections.abc import Iterable

import numpy as np

from mavformation.agent.ports import NeighbourState

HISTORY = 256  # states kept per neighbour (5 s at 50 Hz) unless ``keep_steps``


def same_state(a: NeighbourState, b: NeighbourState) -> bool:
    """Whether ``a`` repeats ``b`` (what a republish or a duplicating network delivers)."""
    same = (a.seq, a.t_s, a.leg_index, a.leg_settled) == (b.seq, b.t_s, b.leg_index, b.leg_settled)
    return (
        same
        and np.array_equal(a.pos_enu_m, b.pos_enu_m)
        and np.array_equal(a.vel_enu_m_s, b.vel_enu_m_s)
    )


class NeighbourTable:
    """Latest and recent states per neighbour, liveliness, and when each state was accepted."""

    def __init__(self, keep_steps: bool = False) -> None:
        """``keep_steps`` (lockstep): keep every state that a later ``at_step`` may ask for,
        however far a neighbour runs ahead (one with no rule waits for no one: it may be
        seconds of mission ahead of us, or done); each lookup drops the states older than its
        answer (lookups come in rising steps). Otherwise the newest ``HISTORY``."""
        self._maxlen = None if keep_steps else HISTORY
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
        if last is not None and state.seq <= last.seq:  # rejoined, its seq started over
            self._history.pop(vid, None)
        self.states[vid] = state
        self._history.setdefault(vid, deque(maxlen=self._maxlen)).append(state)
        self._rx_time_s[vid] = rx_time_s
        self._rejoined.discard(vid)
        return None

    def at_step(self, seq: int) -> dict[int, NeighbourState]:
        """Every neighbour's state of step ``seq``, else its newest older one, else its newest:
        a neighbour running ahead is seen where it was at that step."""
        out: dict[int, NeighbourState] = {}
        for vid, latest in self.states.items():
            hist = self._history.get(vid)
            while hist and len(hist) > 1 and hist[1].seq <= seq:  # no later lookup needs hist[0]
                hist.popleft()
            out[vid] = hist[0] if hist and hist[0].seq <= seq else latest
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
        self._history.pop(vid, None)
        self._rx_time_s.pop(vid, None)
        self.departed.discard(vid)
        self._rejoined.discard(vid)
