"""NeighbourBus over Eclipse Zenoh (key space and payload in docs/zenoh.md, codec in wire.py).

Zenoh delivers samples on its own threads; every piece of shared state below is guarded by one
lock, and a Condition on that lock wakes ``wait_for_step``/``wait_present`` waiters.
"""

from __future__ import annotations

import heapq
import itertools
import logging
import threading
import time
from collections import deque
from collections.abc import Callable, Iterable, Mapping
from typing import TYPE_CHECKING

import zenoh

from mavformation import wire
from mavformation.adapters.zenoh_clock import ZenohClockChannel
from mavformation.adapters.zenoh_config import (
    BusError,
    Mode,
    ZenohSessionConfig,
    _open_session,
    build_zenoh_config,
    loopback_peer_configs,
    mesh_peer_configs,
    zenoh_error_text,
)
from mavformation.faults import FaultInjector, FaultSpec
from mavformation.mission_clock import ClockVote
from mavformation.ports import Clock, MissionBus, NeighbourBus, NeighbourState

__all__ = [
    "BusError",
    "Mode",
    "ZenohNeighbourBus",
    "ZenohSessionConfig",
    "build_zenoh_config",
    "loopback_peer_configs",
    "mesh_peer_configs",
    "zenoh_error_text",
]

HISTORY = 256  # states kept per neighbour (5 s at 50 Hz)

log = logging.getLogger(__name__)

# Drop reasons beyond the payload codec's own (wire.PayloadReason).
BAD_KEY = "bad_key"  # key is not mavformation/<swarm>/vehicles/<id>/state
KEY_MISMATCH = "key_mismatch"  # payload sender differs from the id in the key (spoofing)
OWN_ID = "own_id"  # a remote session publishes with our id: duplicate-id misconfiguration
OUT_OF_ORDER = "out_of_order"  # seq <= last accepted seq from that sender (incl. duplicates)
DELETE = "delete"  # a DELETE sample on a state key
ACCEPTED = "accepted"
_BUS_REASONS = (BAD_KEY, KEY_MISMATCH, OWN_ID, OUT_OF_ORDER, DELETE)
COUNTER_NAMES: tuple[str, ...] = (ACCEPTED, *(r.value for r in wire.PayloadReason), *_BUS_REASONS)

# Fault injection on the receive path (counted only on a bus built with ``faults``).
FAULT_COUNTER_NAMES: tuple[str, ...] = (
    "fault_dropped",
    "fault_delayed",
    "fault_duplicated",
    "fault_reordered",
    "fault_corrupted",
)

CLOSE_TIMEOUT_S = 3.0


class ZenohNeighbourBus:
    """ports.NeighbourBus over Zenoh, with validation, drop counters, staleness and liveliness.

    Policy (docs/zenoh.md): a neighbour, once heard from, stays in ``neighbours()`` until
    ``forget(id)``: a stale one (``stale_ids()``) or a departed one (``departed_ids()``) keeps its
    last known state, so the agent keeps avoiding its last known position.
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
        co-hosted buses' ``deliver``). Both must be quick and must not raise."""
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
        self._states: dict[int, NeighbourState] = {}
        # The last HISTORY accepted states per neighbour, for lockstep's same-step lookups.
        self._history: dict[int, deque[NeighbourState]] = {}
        self._rx_time_s: dict[int, float] = {}  # our clock when the latest state was accepted
        self._present: set[int] = set()
        self._departed: set[int] = set()
        self._rejoined: set[int] = set()  # came back after departing: seq may restart
        self._counters = dict.fromkeys(COUNTER_NAMES, 0)
        self._logged: set[str] = set()
        self._closed = False
        self._injector = FaultInjector(faults, fault_seed) if faults and faults.active else None
        self._delayed: list[tuple[float, int, str, bytes]] = []  # (due, order, key, payload)
        self._delayed_cv = threading.Condition(threading.Lock())
        self._order = itertools.count()
        self._fault_thread: threading.Thread | None = None
        if self._injector is not None:
            self._counters.update(dict.fromkeys(FAULT_COUNTER_NAMES, 0))
            self._fault_thread = threading.Thread(
                target=self._deliver_delayed, name="zenoh-bus-faults", daemon=True
            )
            self._fault_thread.start()

        self._owns_session = session is None
        self._session: zenoh.Session = (
            session if session is not None else _open_session(session_config)
        )
        try:
            self._publisher: zenoh.Publisher = self._session.declare_publisher(
                wire.state_key(swarm, own_id), express=True
            )
            self._subscriber: zenoh.Subscriber[None] = self._session.declare_subscriber(
                wire.state_wildcard(swarm),
                self._on_state_sample,
                allowed_origin=zenoh.Locality.REMOTE,
            )
            liveliness = self._session.liveliness()
            self._alive_subscriber: zenoh.Subscriber[None] = liveliness.declare_subscriber(
                wire.alive_wildcard(swarm), self._on_alive_sample, history=True
            )
            self._token = liveliness.declare_token(wire.alive_key(swarm, own_id))
            self._clock_channel = ZenohClockChannel(self._session, swarm, own_id, on_change)
        except Exception:
            if self._owns_session:
                self._session.close()  # type: ignore[no-untyped-call]  # stub has no annotation
            self._stop_faults()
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
            return dict(self._states)

    def neighbours_at(self, seq: int) -> Mapping[int, NeighbourState]:
        """Every neighbour's state of step ``seq`` (lockstep), else its newest older one, else
        its newest: a neighbour running ahead is seen where it was at that step."""
        out: dict[int, NeighbourState] = {}
        with self._lock:
            for vid, latest in self._states.items():
                best = None
                for st in reversed(self._history.get(vid, ())):
                    if st.seq <= seq:
                        best = st
                        break
                out[vid] = best if best is not None else latest
        return out

    def close(self) -> None:
        """Undeclare everything and close the session; idempotent, bounded by CLOSE_TIMEOUT_S."""
        with self._lock:
            if self._closed:
                return
            self._closed = True
            self._changed.notify_all()
        self._stop_faults()
        worker = threading.Thread(target=self._teardown, name="zenoh-bus-close", daemon=True)
        worker.start()
        worker.join(CLOSE_TIMEOUT_S)
        if worker.is_alive():
            log.warning(
                "zenoh session of vehicle %d did not close within %.1f s",
                self._own_id,
                CLOSE_TIMEOUT_S,
            )

    # --- the mission clock's votes (adapters/zenoh_clock.py) -----------------------------------

    def put_clock_vote(self, vote: ClockVote) -> None:
        if self._closed:
            raise BusError(f"bus of vehicle {self._own_id} is closed")
        try:
            self._clock_channel.put(vote)
        except zenoh.ZError as exc:
            msg = f"bus of vehicle {self._own_id} cannot vote: {zenoh_error_text(exc)}"
            raise BusError(msg) from exc

    def clock_votes(self) -> Mapping[int, ClockVote]:
        return self._clock_channel.votes()

    # --- extras -------------------------------------------------------------------------------

    def deliver(self, key: str, payload: bytes) -> None:
        """A state put by another bus of our shared session (same process), on the same receive
        path as a sample from the network (faults included)."""
        if self._injector is None:
            self._receive(key, payload)
        else:
            self._inject(key, payload)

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
        limit = self._stale_after_s
        with self._lock:
            return {
                vid
                for vid, st in self._states.items()
                if now - st.t_s > limit or now - self._rx_time_s[vid] > limit
            }

    def present_ids(self) -> set[int]:
        """Neighbours whose liveliness token is currently alive."""
        with self._lock:
            return set(self._present)

    def departed_ids(self) -> set[int]:
        """Neighbours whose token has disappeared (and not come back); their state is kept."""
        with self._lock:
            return set(self._departed)

    def forget(self, vehicle_id: int) -> None:
        """Drop everything known about a neighbour (the only way a state leaves neighbours())."""
        with self._lock:
            self._states.pop(vehicle_id, None)
            self._rx_time_s.pop(vehicle_id, None)
            self._departed.discard(vehicle_id)
            self._rejoined.discard(vehicle_id)

    def has_step(self, seq: int, ids: Iterable[int]) -> bool:
        """Every listed neighbour's latest state has seq >= ``seq``, now (never blocks)."""
        wanted = self._neighbour_ids(ids)
        with self._lock:
            return all(v in self._states and self._states[v].seq >= seq for v in wanted)

    def wait_for_step(self, seq: int, ids: Iterable[int], timeout_s: float) -> bool:
        """Block until every listed neighbour's latest state has seq >= ``seq``.

        ``timeout_s`` is wall time (the bus waits on the network). False on timeout or close.
        """
        wanted = self._neighbour_ids(ids)
        return self._wait(
            lambda: all(v in self._states and self._states[v].seq >= seq for v in wanted),
            timeout_s,
        )

    def wait_present(self, ids: Iterable[int], timeout_s: float) -> bool:
        """Block until every listed neighbour's liveliness token is alive (wall-time timeout)."""
        wanted = self._neighbour_ids(ids)
        return self._wait(lambda: wanted <= self._present, timeout_s)

    # --- receive path -------------------------------------------------------------------------

    def _on_state_sample(self, sample: zenoh.Sample) -> None:
        try:
            if sample.kind != zenoh.SampleKind.PUT:
                self._drop(DELETE, f"DELETE on {sample.key_expr}")
                return
            key, payload = str(sample.key_expr), sample.payload.to_bytes()
            if self._injector is None:
                self._receive(key, payload)
            else:
                self._inject(key, payload)
        except Exception:  # never let an exception escape into zenoh's thread
            log.exception("unexpected error handling a sample on %s", sample.key_expr)

    def _receive(self, key: str, payload: bytes) -> None:
        """The single receive path: key + payload in, state accepted or drop counted; then
        ``on_change``. With ``faults``, ``_inject`` sits in front of it (drop, delay, duplicate,
        corrupt)."""
        try:
            self._accept(key, payload)
        finally:
            if self._on_change is not None:
                self._on_change()

    def _accept(self, key: str, payload: bytes) -> None:
        key_id = wire.vehicle_id_from_key(key, self._swarm, "state")
        if key_id is None:
            self._drop(BAD_KEY, f"unexpected key {key!r}")
            return
        try:
            state = wire.decode_state(payload)
        except wire.PayloadError as exc:
            self._drop(exc.reason.value, f"on {key}: {exc}")
            return
        if state.vehicle_id != key_id:
            self._drop(KEY_MISMATCH, f"payload from {state.vehicle_id} published on {key}")
            return
        if key_id == self._own_id:
            self._drop(OWN_ID, f"another session publishes as vehicle {key_id} on {key}")
            return
        rx_time_s = self._clock.now_s()
        with self._lock:
            last = self._states.get(key_id)
            if last is not None and state.seq <= last.seq and key_id not in self._rejoined:
                self._count_locked(OUT_OF_ORDER)
                detail = f"vehicle {key_id} seq {state.seq} after accepted seq {last.seq}"
            else:
                self._states[key_id] = state
                self._history.setdefault(key_id, deque(maxlen=HISTORY)).append(state)
                self._rx_time_s[key_id] = rx_time_s
                self._rejoined.discard(key_id)
                self._counters[ACCEPTED] += 1
                self._changed.notify_all()
                return
        self._log_once(OUT_OF_ORDER, detail)

    def _inject(self, key: str, payload: bytes) -> None:
        """The fault filter in front of ``_receive``: immediate copies now, others later."""
        assert self._injector is not None
        now = time.monotonic()
        with self._delayed_cv:
            before = self._injector.counters()
            copies = self._injector.decide(len(payload))
            after = self._injector.counters()
        with self._lock:
            for name in ("dropped", "duplicated", "reordered", "corrupted"):
                self._counters["fault_" + name] += after[name] - before[name]
            self._counters["fault_delayed"] += sum(1 for c in copies if c.delay_s > 0.0)
        for c in copies:
            data = c.apply(payload)
            if c.delay_s <= 0.0:
                self._receive(key, data)
                continue
            with self._delayed_cv:
                heapq.heappush(self._delayed, (now + c.delay_s, next(self._order), key, data))
                self._delayed_cv.notify()

    def _deliver_delayed(self) -> None:
        while True:
            with self._delayed_cv:
                while True:
                    if self._closed:
                        return
                    if self._delayed and self._delayed[0][0] <= time.monotonic():
                        _, _, key, data = heapq.heappop(self._delayed)
                        break
                    wait = self._delayed[0][0] - time.monotonic() if self._delayed else 0.5
                    self._delayed_cv.wait(max(0.0, wait))
            try:
                self._receive(key, data)
            except Exception:
                log.exception("unexpected error handling a delayed sample on %s", key)

    def _stop_faults(self) -> None:
        thread = self._fault_thread
        if thread is None:
            return
        self._closed = True
        with self._delayed_cv:
            self._delayed.clear()
            self._delayed_cv.notify_all()
        if thread is not threading.current_thread():
            thread.join(1.0)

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
                    self._present.add(vid)
                    if vid in self._departed:
                        # It came back (restart): its seq starts over, so its next state is
                        # accepted whatever its seq; the old state stays until then.
                        self._departed.discard(vid)
                        self._rejoined.add(vid)
                    what = "present"
                else:
                    self._present.discard(vid)
                    self._departed.add(vid)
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
        log.warning(
            "vehicle %d dropped a sample (%s): %s; further drops of this kind only counted",
            self._own_id,
            reason,
            detail,
        )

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
        self._clock_channel.undeclare()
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


if TYPE_CHECKING:  # mypy checks that the adapter satisfies the ports

    def _satisfies_port(bus: ZenohNeighbourBus) -> NeighbourBus:
        return bus

    def _satisfies_mission_port(bus: ZenohNeighbourBus) -> MissionBus:
        return bus
