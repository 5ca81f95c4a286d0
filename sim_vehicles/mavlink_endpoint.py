"""One MAVLink 2 link of a simulated vehicle: a UDP socket, pymavlink's generated codec, a
.tlog recorder, and classification of bad input (no mavutil connection classes).

The codec (``pymavlink.dialects.v20.common.MAVLink``) runs with ``robust_parsing`` so that bad
bytes come back as BAD_DATA / UNKNOWN_<id> messages instead of exceptions. Each UDP datagram is
parsed on its own: bytes left in the parser at the end of a datagram are a truncated frame.
"""

from __future__ import annotations

import logging
import socket
import struct
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, BinaryIO

from pymavlink.dialects.v20 import common as mavlink

from sim_vehicles import signing

log = logging.getLogger("sim_vehicles")

Address = tuple[str, int]


class TlogWriter:
    """Standard .tlog: each record is an 8-byte big-endian UNIX time [us] + one raw frame."""

    def __init__(self, path: str) -> None:
        self._f: BinaryIO = open(path, "wb")  # noqa: SIM115 (closed in close())

    def write(self, frame: bytes, t_unix_s: float | None = None) -> None:
        t = time.time() if t_unix_s is None else t_unix_s
        self._f.write(struct.pack(">Q", int(t * 1e6)) + frame)

    def flush(self) -> None:
        self._f.flush()

    def close(self) -> None:
        self._f.close()


@dataclass
class Counters:
    """Per-vehicle event counters (bad input kinds, misses, ...), logged once per kind."""

    counts: dict[str, int] = field(default_factory=dict)
    name: str = ""

    def bump(self, kind: str, detail: str = "") -> bool:
        """Count ``kind``; returns True the first time (the caller may then say more)."""
        n = self.counts.get(kind, 0) + 1
        self.counts[kind] = n
        if n == 1:
            log.warning(
                "%s: %s%s (logged once; counted)", self.name, kind, f": {detail}" if detail else ""
            )
        return n == 1


class _Sink:
    """File-like object the codec writes packed frames into."""

    def __init__(self, link: MavLink) -> None:
        self._link = link

    def write(self, buf: bytes) -> None:
        self._link.send_raw(bytes(buf))


class MavLink:
    """A UDP MAVLink endpoint bound at ``local`` sending to ``remote`` (replaced by the
    address of the last peer that sent a valid frame, as PX4's UDP links do).

    With ``signing_key``: every frame sent is signed (link id ``link_id``); received frames must
    be validly signed and fresh (``signing.SignatureVerifier``), except the read-only
    ``signing.UNSIGNED_ALLOWED`` messages; rejected ones go to ``on_denied``. Only a signed
    frame moves ``remote`` (an unsigned sender cannot divert the link's telemetry)."""

    def __init__(
        self,
        name: str,
        sysid: int,
        compid: int,
        local: Address,
        remote: Address,
        counters: Counters,
        tlog: TlogWriter | None = None,
        signing_key: bytes | None = None,
        link_id: int = 0,
    ) -> None:
        self.name = name
        self.remote = remote
        self.counters = counters
        self.tlog = tlog
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
        try:
            self.sock.bind(local)
        except OSError as exc:
            self.sock.close()
            raise OSError(f"{name}: cannot bind UDP {local[0]}:{local[1]}: {exc}") from exc
        self.sock.setblocking(False)
        self.codec = mavlink.MAVLink(_Sink(self), srcSystem=sysid, srcComponent=compid)
        self.codec.robust_parsing = True
        self.rx_codec = self.codec
        self.verifier: signing.SignatureVerifier | None = None
        if signing_key is not None:
            signing.enable_outgoing(self.codec, signing_key, link_id)
            self.verifier = signing.SignatureVerifier(signing_key)
            # parse with a key-less codec: pymavlink's own check is unsafe (see signing.py)
            self.rx_codec = mavlink.MAVLink(None, srcSystem=sysid, srcComponent=compid)
            self.rx_codec.robust_parsing = True
        self.sent = 0
        self.received = 0

    def close(self) -> None:
        self.sock.close()

    # ------------------------------------------------------------------ sending
    def send(self, msg: Any) -> None:
        """Pack (MAVLink 2, next sequence number, signed with a key) and send ``msg``."""
        if self.verifier is not None:
            signing.advance_outgoing(self.codec)
        self.codec.send(msg)

    def send_raw(self, frame: bytes) -> None:
        self.sent += 1
        if self.tlog is not None:
            self.tlog.write(frame)
        try:
            self.sock.sendto(frame, self.remote)
        except OSError:
            # nobody listening (ICMP port unreachable) or buffer full: UDP semantics, drop
            self.counters.counts["send_errors"] = self.counters.counts.get("send_errors", 0) + 1

    # ------------------------------------------------------------------ receiving
    def receive(
        self,
        on_bad: Callable[[str, str], None],
        on_denied: Callable[[str, Any], None] | None = None,
    ) -> list[tuple[Any, Address]]:
        """Drain the socket; returns the valid messages with their sender. Bad input is
        reported through ``on_bad(kind, detail)``; with a key, frames refused by signing
        through ``on_denied(verdict, msg)`` (default: ``on_bad(verdict, type)``)."""
        out: list[tuple[Any, Address]] = []
        while True:
            try:
                data, addr = self.sock.recvfrom(65535)
            except (BlockingIOError, InterruptedError):
                return out
            except OSError:  # e.g. ICMP error queued by an earlier sendto: ignore
                continue
            self.received += 1
            if self.tlog is not None:
                self.tlog.write(data)
            for msg in self._parse_datagram(data, on_bad):
                if self.verifier is None:
                    out.append((msg, addr))
                    self.remote = addr
                    continue
                verdict = self.verifier.check(msg)
                if verdict is None:
                    out.append((msg, addr))
                    self.remote = addr
                elif verdict == signing.UNSIGNED and msg.get_type() in signing.UNSIGNED_ALLOWED:
                    out.append((msg, addr))
                elif on_denied is not None:
                    on_denied(verdict, msg)
                else:
                    on_bad(verdict, msg.get_type())

    def _parse_datagram(self, data: bytes, on_bad: Callable[[str, str], None]) -> list[Any]:
        codec = self.rx_codec
        try:
            msgs = codec.parse_buffer(data) or []
        except Exception as exc:  # robust_parsing should prevent this; never crash on input
            msgs = []
            on_bad("parse_error", str(exc))
        leftover = codec.buf_len()
        if leftover:
            on_bad("truncated_frame", f"{leftover} bytes of an incomplete frame dropped")
            codec.buf = bytearray()
            codec.buf_index = 0
            codec.expected_length = mavlink.HEADER_LEN_V1 + 2
        good = []
        for m in msgs:
            kind = classify_bad(m)
            if kind is None:
                good.append(m)
            else:
                on_bad(kind, getattr(m, "reason", m.get_type()))
        return good


def classify_bad(msg: Any) -> str | None:
    """Counter kind of a bad message from the robust parser, or None if it is valid."""
    t = msg.get_type()
    if t == "BAD_DATA":
        reason = str(getattr(msg, "reason", ""))
        if "CRC" in reason:
            return "bad_crc"
        if "prefix" in reason:
            return "bad_prefix"
        if "length" in reason:
            return "bad_length"
        if "signature" in reason:
            return "bad_signature"
        return "bad_data"
    if t.startswith("UNKNOWN_"):
        return "unknown_msgid"
    return None
