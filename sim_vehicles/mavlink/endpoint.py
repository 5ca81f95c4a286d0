"""One MAVLink 2 link of a simulated vehicle: a byte link (UDP, TCP server, serial), pymavlink's
generated codec, a .tlog recorder, and the shared classification of bad input
(mavlink_common.framing; no mavutil connection classes).
"""

from __future__ import annotations

import logging
import struct
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, BinaryIO

from pymavlink.dialects.v20 import common as mavlink

from mavlink_common import signing
from mavlink_common.frame_codec import pack_next
from mavlink_common.framing import FrameParser
from mavlink_common.links import ByteLink, UdpLink, open_link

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

    def count(self, kind: str) -> None:
        """Count ``kind`` silently (expected events: ignored message types, verdict tallies)."""
        self.counts[kind] = self.counts.get(kind, 0) + 1


class MavLink:
    """A MAVLink endpoint of a vehicle over a byte link (mavlink_common.links): by default UDP
    bound at ``local`` sending to ``remote`` (replaced by the address of the last peer that sent a
    valid frame, as PX4's UDP links do); or any link a URL names (``url``: tcpin://, serial://).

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
        url: str | None = None,
    ) -> None:
        self.name = name
        self.counters = counters
        self.tlog = tlog
        try:
            self.link: ByteLink = (
                UdpLink(local, remote, follow_sender=True) if url is None else open_link(url)
            )
        except OSError as exc:
            raise OSError(f"{name}: {exc}") from exc
        # packs only (frame_codec.pack_next); frames go out through send_raw
        self.codec = mavlink.MAVLink(None, srcSystem=sysid, srcComponent=compid)
        self._parser = FrameParser(sysid, compid, self.link.datagram)
        self.verifier: signing.SignatureVerifier | None = None
        if signing_key is not None:
            signing.enable_outgoing(self.codec, signing_key, link_id)
            # the receive parser stays key-less: pymavlink's own check is unsafe (see signing.py)
            self.verifier = signing.SignatureVerifier(signing_key)
        self.sent = 0
        self.received = 0
        self._lost_logged = False

    @property
    def remote(self) -> Address | None:
        """Where frames go now (None: no peer yet, e.g. a TCP server with no client)."""
        return self.link.peer

    def close(self) -> None:
        self.link.close()

    # ------------------------------------------------------------------ sending
    def send(self, msg: Any) -> None:
        """Pack (MAVLink 2, next sequence number, signed with a key) and send ``msg``."""
        self.send_raw(pack_next(self.codec, msg, self.verifier is not None))

    def send_raw(self, frame: bytes) -> None:
        self.sent += 1
        if self.tlog is not None:
            self.tlog.write(frame)
        error = self.link.write(frame)
        if error and error != "send_no_peer":  # UDP semantics: a frame nobody takes is dropped
            self.counters.counts[error] = self.counters.counts.get(error, 0) + 1

    # ------------------------------------------------------------------ receiving
    def receive(
        self,
        on_bad: Callable[[str, str], None],
        on_denied: Callable[[str, Any], None] | None = None,
    ) -> list[tuple[Any, Address]]:
        """Drain the link; returns the valid messages with their sender. Bad input is
        reported through ``on_bad(kind, detail)``; with a key, frames refused by signing
        through ``on_denied(verdict, msg)`` (default: ``on_bad(verdict, type)``)."""
        out: list[tuple[Any, Address]] = []
        for data, addr in self.link.read():
            self.received += 1
            if self.tlog is not None:
                self.tlog.write(data)
            msgs, bad = self._parser.parse(data)
            for kind, detail in bad:
                on_bad(kind, detail)
            for msg in msgs:
                verdict = None if self.verifier is None else self.verifier.check(msg)
                if verdict is None:
                    out.append((msg, addr))
                    self._heard_from(addr)
                elif verdict == signing.UNSIGNED and msg.get_type() in signing.UNSIGNED_ALLOWED:
                    out.append((msg, addr))
                elif on_denied is not None:
                    on_denied(verdict, msg)
                else:
                    on_bad(verdict, msg.get_type())
        if self.link.closed and not self._lost_logged:
            self._lost_logged = True
            log.warning("%s: %s", self.name, self.link.error)
        return out

    def _heard_from(self, addr: Address) -> None:
        if isinstance(self.link, UdpLink):
            self.link.set_peer(addr)
