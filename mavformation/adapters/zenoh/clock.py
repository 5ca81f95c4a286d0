"""The mission clock's votes over Zenoh (mavformation/agent/mission_clock.py): one key per vehicle,
``mavformation/<swarm>/vehicles/<id>/clock``, JSON payload (``ClockVote.encode``).

Declared on the bus's session; the subscriber takes local puts too (the agents of one host share
a session), its own id's votes are ignored. Bad payloads are counted and logged once.
"""

from __future__ import annotations

import logging
import threading
from collections.abc import Callable, Mapping

import zenoh

from mavformation.adapters.zenoh import wire
from mavformation.agent.mission_clock import ClockVote, ClockVoteError

log = logging.getLogger(__name__)


class ZenohClockChannel:
    def __init__(
        self,
        session: zenoh.Session,
        swarm: str,
        own_id: int,
        on_change: Callable[[], None] | None = None,
    ) -> None:
        self._swarm, self._own_id, self._on_change = swarm, own_id, on_change
        self._lock = threading.Lock()
        self._votes: dict[int, ClockVote] = {}
        self.dropped = 0
        self._publisher: zenoh.Publisher = session.declare_publisher(
            wire.clock_key(swarm, own_id), express=True
        )
        self._subscriber: zenoh.Subscriber[None] = session.declare_subscriber(
            wire.clock_wildcard(swarm), self._on_sample
        )

    def put(self, vote: ClockVote) -> None:
        if vote.vehicle_id != self._own_id:
            raise ValueError(f"bus of vehicle {self._own_id} cannot vote for {vote.vehicle_id}")
        self._publisher.put(vote.encode())

    def votes(self) -> Mapping[int, ClockVote]:
        with self._lock:
            return dict(self._votes)

    def undeclare(self) -> None:
        for name in ("_subscriber", "_publisher"):
            try:
                getattr(self, name).undeclare()
            except Exception as exc:  # gone with the session already
                log.debug("undeclaring the clock channel: %s", exc)

    def _on_sample(self, sample: zenoh.Sample) -> None:
        try:
            key = str(sample.key_expr)
            vid = wire.vehicle_id_from_key(key, self._swarm, "clock")
            if vid is None or vid == self._own_id or sample.kind != zenoh.SampleKind.PUT:
                return
            try:
                vote = ClockVote.decode(sample.payload.to_bytes())
            except ClockVoteError as exc:
                self._drop(f"on {key}: {exc}")
                return
            if vote.vehicle_id != vid:
                self._drop(f"vote of {vote.vehicle_id} published on {key}")
                return
            with self._lock:
                self._votes[vid] = vote
            if self._on_change is not None:
                self._on_change()
        except Exception:  # never into zenoh's thread
            log.exception("unexpected error handling a clock vote on %s", sample.key_expr)

    def _drop(self, detail: str) -> None:
        with self._lock:
            self.dropped += 1
            first = self.dropped == 1
        if first:
            log.warning("vehicle %d dropped a clock vote: %s; further drops only counted",
                        self._own_id, detail)  # fmt: skip


__all__ = ["ZenohClockChannel"]
