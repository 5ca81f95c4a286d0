"""One UDP socket speaking MAVLink 2 through pymavlink's generated codec (no mavutil), and the
per-kind counters of everything it drops.

Each datagram is parsed on its own with ``robust_parsing``: bad bytes come back from the codec
as BAD_DATA / UNKNOWN_<id> messages, which are classified and counted, never raised; bytes left
in the parser at the end of a datagram are a truncated frame. Sends go to the peer address
(the vehicle's, once it has spoken), packed under a lock (the codec's sequence number).

With a signing key (MAVLink 2 signing, see ``sim_vehicles/signing.py`` and docs/mavlink.md,
"Signing"): every frame sent is signed with our link id, and only validly signed, fresh frames
are returned; unsigned, badly signed, replayed and stale ones are counted (``signing_*``,
the first of each kind logged) and dropped.
"""

from __future__ import annotations

import logging
import select
import socket
import threading
from typing import Any

from pymavlink.dialects.v20 import common as mavlink

from sim_vehicles import signing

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


def classify_bad(msg: Any) -> str | None:
    """Counter kind of a frame the robust parser could not accept, or None if it is valid."""
    t = msg.get_type()
    if t == "BAD_DATA":
        reason = str(getattr(msg, "reason", "")).lower()
        for word, kind in (
            ("crc", "bad_crc"),
            ("prefix", "bad_prefix"),
            ("length", "bad_length"),
            ("signature", "bad_signature"),
            ("incompat", "bad_flags"),
        ):
            if word in reason:
                return kind
        return "bad_data"
    if t.startswith("UNKNOWN_"):
        return "unknown_msgid"
    return None


class UdpMavlink:
    """A bound UDP socket with a receive codec and a send codec of our own (sysid, compid)."""

    def __init__(
        self,
        local: Address,
        sysid: int,
        compid: int,
        peer: Address | None,
        counters: Counters,
        signing_key: bytes | None = None,
        link_id: int = 0,
    ) -> None:
        self.peer = peer  # where sends go; the caller moves it to the vehicle's address
        self._counters = counters
        self._rx = mavlink.MAVLink(None, sysid, compid)
        self._rx.robust_parsing = True
        self._tx = mavlink.MAVLink(None, sysid, compid)
        self._verifier: signing.SignatureVerifier | None = None
        if signing_key is not None:  # receive codec stays key-less: we verify (signing.py)
            signing.enable_outgoing(self._tx, signing_key, link_id)
            self._verifier = signing.SignatureVerifier(signing_key)
        self._send_lock = threading.Lock()
        self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            self._sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
            self._sock.bind(local)
        except OSError as exc:
            self._sock.close()
            raise OSError(f"cannot bind UDP {local[0]}:{local[1]}: {exc}") from exc
        self._sock.setblocking(False)

    def send(self, msg: Any) -> bool:
        """Pack (MAVLink 2, next sequence number) and send to ``peer``; False if not sent."""
        error, detail = "", ""
        with self._send_lock:
            peer = self.peer
            if peer is None:
                error, detail = "send_no_peer", f"{msg.get_type()}: the vehicle has not spoken yet"
            else:
                if self._verifier is not None:
                    signing.advance_outgoing(self._tx)
                try:
                    buf = msg.pack(self._tx)
                except Exception as exc:  # a field out of its wire range: a bug, not a crash
                    buf, error, detail = b"", "pack_error", f"{msg.get_type()}: {exc!r}"
                if buf:
                    self._tx.seq = (self._tx.seq + 1) % 256
                    try:
                        self._sock.sendto(buf, peer)
                    except OSError as exc:  # nobody listening (ICMP) or buffer full: drop
                        error, detail = "send_errors", str(exc)
        if error:
            self._counters.bump(error, detail)
            return False
        return True

    def wait_readable(self, timeout_s: float) -> bool:
        """True when a datagram is waiting; False on timeout or a closed socket."""
        try:
            ready, _, _ = select.select([self._sock], [], [], max(0.0, timeout_s))
        except (OSError, ValueError):
            return False
        return bool(ready)

    def receive(self) -> list[tuple[Any, Address]]:
        """Drain the socket: the valid messages with their sender; bad input counted."""
        out: list[tuple[Any, Address]] = []
        while True:
            try:
                data, addr = self._sock.recvfrom(65535)
            except (BlockingIOError, InterruptedError):
                return out
            except OSError:  # e.g. ICMP port unreachable of an earlier send, or closed
                if self._sock.fileno() < 0:
                    return out
                continue
            self._counters.bump("rx_datagrams", log_first=False)
            out.extend((m, addr) for m in self._parse(data))

    def _parse(self, data: bytes) -> list[Any]:
        try:
            msgs = self._rx.parse_buffer(data) or []
        except Exception as exc:  # robust_parsing should prevent it; never crash on input
            msgs = []
            self._counters.bump("parse_error", str(exc))
        leftover = self._rx.buf_len()
        if leftover:  # a datagram holds whole frames: the rest is a truncated frame
            self._counters.bump("truncated_frame", f"{leftover} bytes dropped")
            self._rx.buf, self._rx.buf_index = bytearray(), 0
            self._rx.expected_length = mavlink.HEADER_LEN_V1 + 2
        good = []
        for m in msgs:
            kind = classify_bad(m)
            if kind is None and self._verifier is not None:
                verdict = self._verifier.check(m)
                if verdict is not None:
                    self._counters.bump(verdict, f"{m.get_type()} from {m.get_srcSystem()}")
                    continue
            if kind is None:
                good.append(m)
            else:
                self._counters.bump(kind, str(getattr(m, "reason", m.get_type())))
        return good

    def close(self) -> None:
        self._sock.close()
