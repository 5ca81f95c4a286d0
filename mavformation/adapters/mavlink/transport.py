"""The agent's MAVLink 2 transport over any byte link (UDP, TCP, serial: mavlink_common), through
pymavlink's generated codec (no mavutil), and the per-kind counters of everything it drops.

Bad bytes come back from the robust parser as BAD_DATA / UNKNOWN_<id> messages, which are
classified (mavlink_common.framing) and counted, never raised. Sends go to the link's peer
(the vehicle's address, once it has spoken, on a udpin link), packed under a lock.

With a signing key (MAVLink 2 signing, see ``mavlink_common/signing.py`` and docs/mavlink.md,
"Signing"): every frame sent is signed with our link id, and only validly signed, fresh frames
are returned; unsigned, badly signed, replayed and stale ones are counted (``signing_*``,
the first of each kind logged) and dropped.
"""

from __future__ import annotations

import logging
import threading
from typing import Any

from pymavlink.dialects.v20 import common as mavlink

from mavlink_common import signing
from mavlink_common.frame_codec import pack_next
from mavlink_common.framing import FrameParser
from mavlink_common.links import ByteLink, UdpLink

__all__ = ["Counters", "MavlinkTransport"]

log = logging.getLogger(__name__)

Address = tuple[str, int]


class Counters:
    """Event counts by kind; the first of each kind is logged. A leaf lock (thread-safe)."""

    def __init__(self, name: str) -> None:
        self._name = name
        self._lock = threading.Lock()
        self._counts: dict[str, int] = {}

    def bump(self, kind: str, detail: str = "", log_first: bool = True) -> None:
        with self._lock:
            n = self._counts.get(kind, 0) + 1
            self._counts[kind] = n
        if n == 1 and log_first:
            extra = f": {detail}" if detail else ""
            log.warning("%s: %s%s (logged once; counted)", self._name, kind, extra)

    def snapshot(self) -> dict[str, int]:
        with self._lock:
            return dict(self._counts)


class MavlinkTransport:
    """A byte link (UDP, TCP, serial: mavlink_common.links) with a receive parser and a send
    codec of our own (sysid, compid)."""

    def __init__(
        self,
        link: ByteLink,
        sysid: int,
        compid: int,
        counters: Counters,
        signing_key: bytes | None = None,
        link_id: int = 0,
    ) -> None:
        self.link = link
        self._counters = counters
        self._rx = FrameParser(sysid, compid, link.datagram)
        self._tx = mavlink.MAVLink(None, sysid, compid)
        self._verifier: signing.SignatureVerifier | None = None
        if signing_key is not None:  # receive codec stays key-less: we verify (signing.py)
            signing.enable_outgoing(self._tx, signing_key, link_id)
            self._verifier = signing.SignatureVerifier(signing_key)
        self._send_lock = threading.Lock()
        self._lost_reported = False

    @property
    def peer(self) -> Address | None:
        """Where sends go (None until known: a udpin link learns it from the vehicle)."""
        return self.link.peer

    def heard_from(self, addr: Address | None) -> None:
        """A valid frame of the vehicle came from ``addr``: answer there (udpin)."""
        if addr is not None and isinstance(self.link, UdpLink):
            self.link.set_peer(addr)

    def send(self, msg: Any) -> bool:
        """Pack (MAVLink 2, next sequence number) and send to the peer; False if not sent."""
        error, detail = "", ""
        with self._send_lock:
            if self.link.peer is None:
                error, detail = "send_no_peer", f"{msg.get_type()}: the vehicle has not spoken yet"
            else:
                try:
                    buf = pack_next(self._tx, msg, self._verifier is not None)
                except Exception as exc:  # a field out of its wire range: a bug, not a crash
                    buf, error, detail = b"", "pack_error", f"{msg.get_type()}: {exc!r}"
                if buf:
                    error = self.link.write(buf)
                    detail = self.link.error or msg.get_type()
        if error:
            self._counters.bump(error, detail)
            return False
        return True

    def wait_readable(self, timeout_s: float) -> bool:
        """True when input is waiting; False on timeout or a closed link."""
        return self.link.wait_readable(timeout_s)

    def receive(self) -> list[tuple[Any, Address]]:
        """Drain the link: the valid messages with their sender; bad input counted."""
        out: list[tuple[Any, Address]] = []
        for data, addr in self.link.read():
            kind = "rx_datagrams" if self.link.datagram else "rx_chunks"
            self._counters.bump(kind, log_first=False)
            out.extend((m, addr) for m in self._parse(data))
        if self.link.closed and not self._lost_reported:
            self._lost_reported = True
            self._counters.bump("link_lost", self.link.error)
        return out

    def _parse(self, data: bytes) -> list[Any]:
        msgs, bad = self._rx.parse(data)
        for kind, detail in bad:
            self._counters.bump(kind, detail)
        good = []
        for m in msgs:
            if self._verifier is not None:
                verdict = self._verifier.check(m)
                if verdict is not None:
                    self._counters.bump(verdict, f"{m.get_type()} from {m.get_srcSystem()}")
                    continue
            good.append(m)
        return good

    def close(self) -> None:
        self.link.close()
