"""Network fault model: what happens to each packet (pure: no sockets, no clock).

A ``FaultSpec`` gives the rates; a seeded ``FaultInjector`` decides, packet by packet, whether it
is dropped, and otherwise after what delay it is delivered, whether a second copy is delivered,
and whether one byte of it is flipped. Used by the UDP relay between an agent and its vehicle
(``mavformation.launch.udp_relay``) and by the Zenoh bus's receive path
(``ZenohNeighbourBus(faults=)``).

Per packet, in this order (each an independent draw):
- loss: dropped with probability ``loss`` (nothing else happens to it);
- delay: delivered after ``delay_ms + U(0, jitter_ms)`` (so jitter alone already reorders packets
  sent closer together than the jitter);
- reorder: with probability ``reorder`` held ``reorder_ms`` more, so that later packets overtake it;
- duplicate: with probability ``duplicate`` a second copy follows, with its own delay draw;
- corrupt: with probability ``corrupt`` (per copy) one byte is XOR-ed with a non-zero mask.
"""

from __future__ import annotations

import random
from dataclasses import dataclass, fields

RATE_FIELDS = ("loss", "duplicate", "reorder", "corrupt")
DELAY_FIELDS = ("delay_ms", "jitter_ms", "reorder_ms")
COUNTER_NAMES = ("packets", "dropped", "delivered", "duplicated", "reordered", "corrupted")


@dataclass(frozen=True)
class FaultSpec:
    """Fault rates of one direction of a link.

    loss, duplicate, reorder, corrupt: probabilities per packet, in [0, 1].
    delay_ms: fixed added latency [ms], >= 0.
    jitter_ms: extra latency drawn uniformly from [0, jitter_ms] per packet [ms], >= 0.
    reorder_ms: extra hold of a reordered packet [ms], >= 0 (default 30 ms: longer than the
        20 ms state period, so the next state overtakes it).
    """

    loss: float = 0.0
    delay_ms: float = 0.0
    jitter_ms: float = 0.0
    duplicate: float = 0.0
    reorder: float = 0.0
    corrupt: float = 0.0
    reorder_ms: float = 30.0

    def __post_init__(self) -> None:
        for f in fields(self):
            v = getattr(self, f.name)
            if isinstance(v, bool) or not isinstance(v, int | float):
                raise ValueError(f"fault {f.name}: must be a number, got {v!r}")
            if f.name in RATE_FIELDS and not 0.0 <= v <= 1.0:
                raise ValueError(f"fault {f.name}: a probability must be in [0, 1], got {v!r}")
            if f.name in DELAY_FIELDS and not 0.0 <= v < float("inf"):
                raise ValueError(f"fault {f.name}: must be a finite time >= 0 ms, got {v!r}")
            object.__setattr__(self, f.name, float(v))

    @property
    def active(self) -> bool:
        """True if this spec changes anything about a packet."""
        return any(getattr(self, n) > 0.0 for n in (*RATE_FIELDS, "delay_ms", "jitter_ms"))

    def describe(self) -> str:
        parts = [f"{n}={getattr(self, n):g}" for n in (*RATE_FIELDS, "delay_ms", "jitter_ms")]
        return " ".join(p for p in parts if not p.endswith("=0"))


@dataclass(frozen=True)
class Delivery:
    """One copy of a packet to deliver: after ``delay_s``; byte ``flip_at`` XOR ``flip_mask``
    (``flip_at`` None: unchanged)."""

    delay_s: float
    flip_at: int | None = None
    flip_mask: int = 0

    def apply(self, data: bytes) -> bytes:
        if self.flip_at is None or not data:
            return data
        buf = bytearray(data)
        buf[self.flip_at] ^= self.flip_mask
        return bytes(buf)


class FaultInjector:
    """Per-packet decisions for one ``FaultSpec`` from a seeded generator (not thread-safe:
    give each direction its own injector, or guard it)."""

    def __init__(self, spec: FaultSpec, seed: int | None = None) -> None:
        self.spec = spec
        self._rng = random.Random(seed)
        self._counters = dict.fromkeys(COUNTER_NAMES, 0)

    def decide(self, size: int) -> tuple[Delivery, ...]:
        """The copies of a packet of ``size`` bytes to deliver (empty: dropped)."""
        s, rng = self.spec, self._rng
        c = self._counters
        c["packets"] += 1
        if s.loss > 0.0 and rng.random() < s.loss:
            c["dropped"] += 1
            return ()
        copies = [self._copy(size, first=True)]
        if s.duplicate > 0.0 and rng.random() < s.duplicate:
            c["duplicated"] += 1
            copies.append(self._copy(size, first=False))
        c["delivered"] += len(copies)
        return tuple(copies)

    def _copy(self, size: int, first: bool) -> Delivery:
        s, rng = self.spec, self._rng
        delay_ms = s.delay_ms + (rng.uniform(0.0, s.jitter_ms) if s.jitter_ms > 0.0 else 0.0)
        if first and s.reorder > 0.0 and rng.random() < s.reorder:
            self._counters["reordered"] += 1
            delay_ms += s.reorder_ms
        if s.corrupt > 0.0 and size > 0 and rng.random() < s.corrupt:
            self._counters["corrupted"] += 1
            return Delivery(delay_ms / 1e3, rng.randrange(size), rng.randrange(1, 256))
        return Delivery(delay_ms / 1e3)

    def counters(self) -> dict[str, int]:
        return dict(self._counters)


__all__ = ["COUNTER_NAMES", "Delivery", "FaultInjector", "FaultSpec"]
