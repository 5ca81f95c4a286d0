"""The agents' votes over Zenoh: the mission clock's (mavformation/agent/mission_clock.py) and the
derived world's (mavformation/agent/mission_world.py). One key per vehicle and kind,
``mavformation/<swarm>/vehicles/<id>/clock`` and ``.../<id>/world``, JSON payloads (the votes'
``encode``).

Declared on the bus's session; the subscriber takes local puts too (the agents of one host share
a session), its own id's votes are ignored. Bad payloads are counted and logged once.
"""

from __future__ import annotations

import logging
import threading
from collections.abc import Callable, Mapping
from typing import Generic, Protocol, TypeVar

import zenoh

from mavformation.adapters.zenoh import wire
from mavformation.adapters.zenoh.config import BusError, zenoh_error_text
from mavformation.agent.mission_clock import ClockVote, ClockVoteError
from mavformation.agent.mission_world import WorldVote, WorldVoteError

log = logging.getLogger(__name__)


class _Vote(Protocol):
    @property
    def vehicle_id(self) -> int: ...

    def encode(self) -> bytes: ...


V = TypeVar("V", bound=_Vote)
_KEYS = {
    "clock": (wire.clock_key, wire.clock_wildcard),
    "world": (wire.world_key, wire.world_wildcard),
}


class ZenohVoteChannel(Generic[V]):
    def __init__(
        self,
        session: zenoh.Session,
        swarm: str,
        own_id: int,
        leaf: str,
        decode: Callable[[bytes], V],
        on_change: Callable[[], None] | None = None,
    ) -> None:
        self._swarm, self._own_id, self._on_change = swarm, own_id, on_change
        self._leaf, self._decode = leaf, decode
        self._lock = threading.Lock()
        self._votes: dict[int, V] = {}
        self.dropped = 0
        self._closed = False
        key, wildcard = _KEYS[leaf]
        self._publisher: zenoh.Publisher = session.declare_publisher(
            key(swarm, own_id), express=True
        )
        self._subscriber: zenoh.Subscriber[None] = session.declare_subscriber(
            wildcard(swarm), self._on_sample
        )

    def put(self, vote: V) -> None:
        """Publish our vote; BusError when the bus is closed or zenoh refuses."""
        if vote.vehicle_id != self._own_id:
            raise ValueError(f"bus of vehicle {self._own_id} cannot vote for {vote.vehicle_id}")
        if self._closed:
            raise BusError(f"bus of vehicle {self._own_id} is closed")
        try:
            self._publisher.put(vote.encode())
        except zenoh.ZError as exc:
            msg = f"bus of vehicle {self._own_id} cannot vote: {zenoh_error_text(exc)}"
            raise BusError(msg) from exc

    def votes(self) -> Mapping[int, V]:
        with self._lock:
            return dict(self._votes)

    def undeclare(self) -> None:
        self._closed = True
        for name in ("_subscriber", "_publisher"):
            try:
                getattr(self, name).undeclare()
            except Exception as exc:  # gone with the session already
                log.debug("undeclaring the %s channel: %s", self._leaf, exc)

    def _on_sample(self, sample: zenoh.Sample) -> None:
        try:
            key = str(sample.key_expr)
            vid = wire.vehicle_id_from_key(key, self._swarm, self._leaf)
            if vid is None or vid == self._own_id or sample.kind != zenoh.SampleKind.PUT:
                return
            try:
                vote = self._decode(sample.payload.to_bytes())
            except (ClockVoteError, WorldVoteError) as exc:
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
            log.exception("unexpected error handling a %s vote on %s", self._leaf,
                          sample.key_expr)  # fmt: skip

    def _drop(self, detail: str) -> None:
        with self._lock:
            self.dropped += 1
            first = self.dropped == 1
        if first:
            log.warning("vehicle %d dropped a %s vote: %s; further drops only counted",
                        self._own_id, self._leaf, detail)  # fmt: skip


def clock_channel(
    session: zenoh.Session, swarm: str, own_id: int, on_change: Callable[[], None] | None = None
) -> ZenohVoteChannel[ClockVote]:
    return ZenohVoteChannel(session, swarm, own_id, "clock", ClockVote.decode, on_change)


def world_channel(
    session: zenoh.Session, swarm: str, own_id: int, on_change: Callable[[], None] | None = None
) -> ZenohVoteChannel[WorldVote]:
    return ZenohVoteChannel(session, swarm, own_id, "world", WorldVote.decode, on_change)


__all__ = ["ZenohVoteChannel", "clock_channel", "world_channel"]
