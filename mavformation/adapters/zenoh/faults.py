"""The fault filter in front of a Zenoh bus's receive path (mavformation.launch.faults decides, this
delivers): drop, delay with jitter, reorder, duplicate, corrupt one byte. Delayed copies are
handed over by one thread, in due order."""

from __future__ import annotations

import heapq
import itertools
import logging
import threading
import time
from collections.abc import Callable

from mavformation.launch.faults import FaultInjector, FaultSpec

log = logging.getLogger(__name__)

# What the filter counts (the bus adds them to its counters).
FAULT_COUNTER_NAMES: tuple[str, ...] = (
    "fault_dropped",
    "fault_delayed",
    "fault_duplicated",
    "fault_reordered",
    "fault_corrupted",
)


class FaultyReceiver:
    """``submit(key, payload)`` -> ``receive(key, data)`` for each copy the faults let through,
    at once or after its delay; ``count(deltas)`` gets every change of FAULT_COUNTER_NAMES."""

    def __init__(
        self,
        spec: FaultSpec,
        seed: int | None,
        receive: Callable[[str, bytes], None],
        count: Callable[[dict[str, int]], None],
    ) -> None:
        self._injector = FaultInjector(spec, seed)
        self._receive = receive
        self._count = count
        self._delayed: list[tuple[float, int, str, bytes]] = []  # (due, order, key, payload)
        self._cv = threading.Condition(threading.Lock())
        self._order = itertools.count()
        self._closed = False
        self._thread = threading.Thread(target=self._deliver_delayed, name="zenoh-bus-faults")
        self._thread.daemon = True
        self._thread.start()

    def submit(self, key: str, payload: bytes) -> None:
        """Immediate copies now (caller's thread), the others later (the filter's thread)."""
        now = time.monotonic()
        with self._cv:
            before = self._injector.counters()
            copies = self._injector.decide(len(payload))
            after = self._injector.counters()
        deltas = {
            "fault_" + name: after[name] - before[name]
            for name in ("dropped", "duplicated", "reordered", "corrupted")
        }
        deltas["fault_delayed"] = sum(1 for c in copies if c.delay_s > 0.0)
        self._count(deltas)
        for c in copies:
            data = c.apply(payload)
            if c.delay_s <= 0.0:
                self._receive(key, data)
                continue
            with self._cv:
                heapq.heappush(self._delayed, (now + c.delay_s, next(self._order), key, data))
                self._cv.notify()

    def close(self) -> None:
        """Drop what is still delayed and stop the thread (bounded: 1 s); idempotent."""
        with self._cv:
            self._closed = True
            self._delayed.clear()
            self._cv.notify_all()
        if self._thread is not threading.current_thread():
            self._thread.join(1.0)

    def _deliver_delayed(self) -> None:
        while True:
            with self._cv:
                while True:
                    if self._closed:
                        return
                    if self._delayed and self._delayed[0][0] <= time.monotonic():
                        _, _, key, data = heapq.heappop(self._delayed)
                        break
                    wait = self._delayed[0][0] - time.monotonic() if self._delayed else 0.5
                    self._cv.wait(max(0.0, wait))
            try:
                self._receive(key, data)
            except Exception:
                log.exception("unexpected error handling a delayed sample on %s", key)
