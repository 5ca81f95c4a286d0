"""NeighbourBus over Eclipse Zenoh (key space and payload in docs/zenoh.md, codec in wire.py).

Zenoh delivers samples on its own threads; every piece of shared state below is guarded by one
lock, and a Condition on that lock wakes ``wait_for_step``/``wait_present`` waiters.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable, Iterable, Mapping
from typing import TYPE_CHECKING

import zenoh

from mavformation.adapters.zenoh import wire
from mavformation.adapters.zenoh.clock import clock_channel, world_channel
from mavformation.adapters.zenoh.config import (
    BusError,
    ZenohSessionConfig,
    open_session,
    zenoh_error_text,
)
from mavformation.adapters.zenoh.faults import FAULT_COUNTER_NAMES, FaultyReceiver
from mavformation.adapters.zenoh.neighbour_table import NeighbourTable, same_state
from mavformation.agent.mission_clock import ClockVote
from mavformation.agent.mission_world import WorldVote
from mavformation.agent.ports import Clock, MissionBus, NeighbourState
from mavformation.launch.faults import FaultSpec

log = logging.getLogger(__name__)

# Drop reasons beyond the payload codec's own (wire.PayloadReason).
BAD_KEY, KEY_MISMATCH = wire.BAD_KEY, wire.KEY_MISMATCH  # decode_keyed's own
OWN_ID = "own_id"  # a remote session publishes with our id: duplicate-id misconfiguration
OUT_OF_ORDER = "out_of_order"  # seq <= last accepted seq from that sender, not a repeat of it
DUPLICATE = "duplicate"  # the last accepted state again (a parked lockstep step's republish)
DELETE = "delete"  # a DELETE sample on a state key
ACCEPTED = "accepted"
_BUS_REASONS = (BAD_KEY, KEY_MISMATCH, OWN_ID, OUT_OF_ORDER, DUPLICATE, DELETE)
COUNTER_NAMES: tuple[str, ...] = (ACCEPTED, *(r.value for r in wire.PayloadReason), *_BUS_REASONS)

CLOSE_TIMEOUT_S = 3.0


class ZenohNeighbourBus:
    """ports.NeighbourBus over Zenoh, with validation, drop counters, staleness and liveliness.

    What it keeps of its neighbours and the policy that keeps it: neighbour_table.py.
    """

    def __init__(
        self,
        own_id: int,
        swarm: str,
        session_config: ZenohSessionConfig,
        clock: Clock,
        stale_after_s: float = 0.5,
        faults: FaultSpec | None = None,
        fault_seed: int | None = None,
        session: zenoh.Session | None = None,
        on_change: Callable[[], None] | None = None,
        on_publish: Callable[[str, bytes], None] | None = None,
        keep_steps: bool = False,
        subscribe_states: bool = True,
    ) -> None:
        """``faults``: applied to every received state sample before decoding (tests and
        ``mavformation agent --zenoh-loss ...``): drop, delay with jitter, reorder, duplicate,
        corrupt one byte; each counted as ``fault_*`` in ``counters()``.

        ``session``: an open session shared with other buses of the same process (an agent
        host); ``session_config`` is then unused and ``close`` leaves the session open. Zenoh
        does not deliver a session's own puts to this bus (remote origin only): the host hands
        them over with ``deliver``.

        Public callbacks (an agent host's loop sleeps on them): ``on_change()`` after every
        received state sample is accepted or dropped and every liveliness change, on Zenoh's
        thread; ``on_publish(key, payload)`` after each own put (the host hands it to the
        co-hosted buses' ``deliver``). Both must be quick and must not raise. ``keep_steps``:
        lockstep's, see neighbour_table.NeighbourTable. ``subscribe_states=False``: no state
        subscriber of its own (a host's one feeds ``receive_sample`` and ``receive_state``)."""
        if not 1 <= own_id <= wire.MAX_VEHICLE_ID:
            raise ValueError(f"own_id must be in 1..{wire.MAX_VEHICLE_ID}, got {own_id}")
        if not stale_after_s > 0.0:
            raise ValueError(f"stale_after_s must be > 0 s, got {stale_after_s}")
        self._own_id = own_id
        self._swarm = wire.validate_swarm(swarm)
        self._clock = clock
        self._stale_after_s = stale_after_s
        self._on_change = on_change
        self._on_publish = on_publish
        self._lock = threading.Lock()
        self._changed = threading.Condition(self._lock)
        self._table = NeighbourTable(keep_steps)  # guarded by _lock
        self._counters = dict.fromkeys(COUNTER_NAMES, 0)
        self._logged: set[str] = set()
        self._closed = False
        self._faults: FaultyReceiver | None = None  # in front of _receive (counted fault_*)
        if faults is not None and faults.active:
            self._counters.update(dict.fromkeys(FAULT_COUNTER_NAMES, 0))
            self._faults = FaultyReceiver(faults, fault_seed, self._receive, self._count_faults)

        self._owns_session = session is None
        self._session: zenoh.Session = session or open_session(session_config)
        try:
            cc = zenoh.CongestionControl  # lockstep loses no state (docs/lockstep.md)
            self._publisher: zenoh.Publisher = self._session.declare_publisher(
                wire.state_key(swarm, own_id), express=True,
                congestion_control=cc.BLOCK if keep_steps else cc.DROP,
            )  # fmt: skip
            self._subscriber: zenoh.Subscriber[None] | None = None if not subscribe_states else (
                self._session.declare_subscriber(wire.state_wildcard(swarm), self.receive_sample,
                                                 allowed_origin=zenoh.Locality.REMOTE))  # fmt: skip
            liveliness = self._session.liveliness()
            self._alive_subscriber: zenoh.Subscriber[None] = liveliness.declare_subscriber(
                wire.alive_wildcard(swarm), self._on_alive_sample, history=True
            )
            self._token = liveliness.declare_token(wire.alive_key(swarm, own_id))
            self._clock_channel = clock_channel(self._session, swarm, own_id, on_change)
            self._world_channel = world_channel(self._session, swarm, own_id, on_change)
        except Exception:
            if self._owns_session:
                self._session.close()  # type: ignore[no-untyped-call]  # stub has no annotation
            if self._faults is not None:
                self._faults.close()
            raise

    # --- NeighbourBus -------------------------------------------------------------------------

    def publish(self, state: NeighbourState) -> None:
        """Send our own state (``state.vehicle_id`` must be our id)."""
        if state.vehicle_id != self._own_id:
            raise ValueError(f"bus of vehicle {self._own_id} cannot publish {state.vehicle_id}")
        payload = wire.encode_state(state)
        if self._closed:
            raise BusError(f"bus of vehicle {self._own_id} is closed")
        try:
            self._publisher.put(payload)
        except zenoh.ZError as exc:
            msg = f"bus of vehicle {self._own_id} cannot publish: {zenoh_error_text(exc)}"
            raise BusError(msg) from exc
        if self._on_publish is not None:
            self._on_publish(wire.state_key(self._swarm, self._own_id), payload)

    def neighbours(self) -> Mapping[int, NeighbourState]:
        """Latest accepted state of every neighbour heard from (stale and departed included)."""
        with self._lock:
            return dict(self._table.states)

    def neighbours_at(self, seq: int) -> Mapping[int, NeighbourState]:
        """Every neighbour's state of step ``seq`` (lockstep), else its newest older one, else
        its newest: a neighbour running ahead is seen where it was at that step."""
        with self._lock:
            return self._table.at_step(seq)

    def close(self) -> None:
        """Undeclare everything and close the session; idempotent, bounded by CLOSE_TIMEOUT_S."""
        with self._lock:
            if self._closed:
                return
            self._closed = True
            self._changed.notify_all()
        if self._faults is not None:
            self._faults.close()
        worker = threading.Thread(target=self._teardown, name="zenoh-bus-close", daemon=True)
        worker.start()
        worker.join(CLOSE_TIMEOUT_S)
        if worker.is_alive():
            log.warning(
                "zenoh session of vehicle %d did not close within %.1f s",
                self._own_id,
                CLOSE_TIMEOUT_S,
            )

    # --- the mission clock's and the derived world's votes (clock.py) -------------------------

    def put_clock_vote(self, vote: ClockVote) -> None:
        self._clock_channel.put(vote)

    def clock_votes(self) -> Mapping[int, ClockVote]:
        return self._clock_channel.votes()

    def put_world_vote(self, vote: WorldVote) -> None:
        self._world_channel.put(vote)

    def world_votes(self) -> Mapping[int, WorldVote]:
        return self._world_channel.votes()

    # --- extras -------------------------------------------------------------------------------

    def deliver(self, key: str, payload: bytes) -> None:
        """A state put by another bus of our shared session (same process), on the same receive
        path as a sample from the network (faults included)."""
        self._submit(key, payload)

    @property
    def own_id(self) -> int:
        return self._own_id

    @property
    def own_key(self) -> str:
        """The key this bus puts its states on."""
        return wire.state_key(self._swarm, self._own_id)

    def counters(self) -> dict[str, int]:
        """Received samples by outcome: "accepted" and one counter per drop reason."""
        with self._lock:
            return dict(self._counters)

    def stale_ids(self) -> set[int]:
        """Neighbours whose latest state is older than stale_after_s on our clock.

        Old means either its measurement time t_s or the time we accepted it is more than
        stale_after_s before now (so a sender clock running ahead cannot hide a silent sender).
        """
        now = self._clock.now_s()
        with self._lock:
            return self._table.stale(now, self._stale_after_s)

    def present_ids(self) -> set[int]:
        """Neighbours whose liveliness token is currently alive."""
        with self._lock:
            return set(self._table.present)

    def departed_ids(self) -> set[int]:
        """Neighbours whose token has disappeared (and not come back); their state is kept."""
        with self._lock:
            return set(self._table.departed)

    def forget(self, vehicle_id: int) -> None:
        """Drop everything known about a neighbour (the only way a state leaves neighbours())."""
        with self._lock:
            self._table.forget(vehicle_id)

    def has_step(self, seq: int, ids: Iterable[int]) -> bool:
        """Every listed neighbour's latest state has seq >= ``seq``, now (never blocks)."""
        wanted = self._neighbour_ids(ids)
        with self._lock:
            return self._table.has_step(seq, wanted)

    def wait_for_step(self, seq: int, ids: Iterable[int], timeout_s: float) -> bool:
        """Block until every listed neighbour's latest state has seq >= ``seq``.

        ``timeout_s`` is wall time (the bus waits on the network). False on timeout or close.
        """
        wanted = self._neighbour_ids(ids)
        return self._wait(lambda: self._table.has_step(seq, wanted), timeout_s)

    def wait_present(self, ids: Iterable[int], timeout_s: float) -> bool:
        """Block until every listed neighbour's liveliness token is alive (wall-time timeout)."""
        wanted = self._neighbour_ids(ids)
        return self._wait(lambda: wanted <= self._table.present, timeout_s)

    # --- receive path -------------------------------------------------------------------------

    def receive_sample(self, sample: zenoh.Sample) -> None:
        """A sample of the states' key space (this bus's subscriber, or a host's)."""
        try:
            if sample.kind != zenoh.SampleKind.PUT:
                self._drop(DELETE, f"DELETE on {sample.key_expr}")
                return
            key, payload = str(sample.key_expr), sample.payload.to_bytes()
            self._submit(key, payload)
        except Exception:  # never let an exception escape into zenoh's thread
            log.exception("unexpected error handling a sample on %s", sample.key_expr)

    def _submit(self, key: str, payload: bytes) -> None:
        if self._faults is None:
            self._receive(key, payload)
        else:
            self._faults.submit(key, payload)

    def _count_faults(self, deltas: dict[str, int]) -> None:
        with self._lock:
            for name, n in deltas.items():
                self._counters[name] += n

    def _receive(self, key: str, payload: bytes) -> None:
        """The single receive path: key + payload in, state accepted or drop counted; then
        ``on_change``. With ``faults``, the fault filter (zenoh_faults.py) sits in front of it
        (drop, delay, duplicate, corrupt)."""
        try:
            self._accept(key, payload)
        finally:
            if self._on_change is not None:
                self._on_change()

    def receive_state(self, state: NeighbourState) -> None:
        """A state ``wire.decode_keyed`` accepted, decoded once for several buses (no faults):
        the receive path from there on, then ``on_change``."""
        try:
            self._accept_state(state)
        finally:
            if self._on_change is not None:
                self._on_change()

    def _accept(self, key: str, payload: bytes) -> None:
        got = wire.decode_keyed(key, payload, self._swarm)
        self._drop(*got) if isinstance(got, tuple) else self._accept_state(got)

    def _accept_state(self, state: NeighbourState) -> None:
        key_id = state.vehicle_id
        if key_id == self._own_id:
            key = wire.state_key(self._swarm, key_id)
            self._drop(OWN_ID, f"another session publishes as vehicle {key_id} on {key}")
            return
        rx_time_s = self._clock.now_s()
        with self._lock:
            last = self._table.accept(state, rx_time_s)
            if last is None:
                self._counters[ACCEPTED] += 1
                self._changed.notify_all()
                return
            if same_state(state, last):  # expected in lockstep: counted, never logged
                self._count_locked(DUPLICATE)
                return
            self._count_locked(OUT_OF_ORDER)
        self._log_once(
            OUT_OF_ORDER, f"vehicle {key_id} seq {state.seq} after accepted seq {last.seq}"
        )

    def _on_alive_sample(self, sample: zenoh.Sample) -> None:
        try:
            key = str(sample.key_expr)
            vid = wire.vehicle_id_from_key(key, self._swarm, "alive")
            if vid is None:
                self._log_once("bad_alive_key", f"ignoring liveliness token {key!r}")
                return
            if vid == self._own_id:
                return
            with self._lock:
                if sample.kind == zenoh.SampleKind.PUT:
                    self._table.token_alive(vid)
                    what = "present"
                else:
                    self._table.token_gone(vid)
                    what = "departed"
                self._changed.notify_all()
            log.info("vehicle %d sees vehicle %d %s", self._own_id, vid, what)
            if self._on_change is not None:
                self._on_change()
        except Exception:
            log.exception("unexpected error handling liveliness sample %s", sample.key_expr)

    # --- helpers ------------------------------------------------------------------------------

    def _drop(self, reason: str, detail: str) -> None:
        with self._lock:
            self._count_locked(reason)
        self._log_once(reason, detail)

    def _count_locked(self, reason: str) -> None:
        self._counters[reason] = self._counters.get(reason, 0) + 1

    def _log_once(self, reason: str, detail: str) -> None:
        with self._lock:
            if reason in self._logged:
                return
            self._logged.add(reason)
        log.warning("vehicle %d dropped a sample (%s): %s; further drops of this kind only counted",
                    self._own_id, reason, detail)  # fmt: skip

    def _neighbour_ids(self, ids: Iterable[int]) -> frozenset[int]:
        wanted = frozenset(ids)
        if self._own_id in wanted:
            raise ValueError(f"vehicle {self._own_id} cannot wait for its own state")
        return wanted

    def _wait(self, predicate: Callable[[], bool], timeout_s: float) -> bool:
        deadline = time.monotonic() + timeout_s
        with self._changed:
            while not predicate():
                remaining = deadline - time.monotonic()
                if self._closed or remaining <= 0.0:
                    return False
                self._changed.wait(remaining)
            return True

    def _teardown(self) -> None:
        for channel in (self._clock_channel, self._world_channel):
            channel.undeclare()
        for name in ("_token", "_alive_subscriber", "_subscriber", "_publisher"):
            try:
                getattr(self, name).undeclare()
            except Exception as exc:  # already gone with the session: nothing left to release
                log.debug("undeclaring %s: %s", name, exc)
        if not self._owns_session:
            return
        try:
            self._session.close()  # type: ignore[no-untyped-call]  # stub has no annotation
        except Exception as exc:
            log.warning("closing zenoh session of vehicle %d: %s", self._own_id, exc)


if TYPE_CHECKING:  # mypy checks that the adapter satisfies the port (a MissionBus)

    def _satisfies_mission_port(bus: ZenohNeighbourBus) -> MissionBus:
        return bus
