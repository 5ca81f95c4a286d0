"""MAVLink 2 message signing for the simulated vehicles (and reused by the agent's transport).

A signed MAVLink 2 frame carries a 13-byte trailer: link id (1 byte), timestamp (6 bytes, little
endian, units of 10 us since 2015-01-01 00:00 UTC) and the first 6 bytes of
SHA-256(secret key + header + payload + CRC + link id + timestamp).

Outgoing: the pymavlink codec signs (``enable_outgoing``); we keep its timestamp at least the wall
clock before every send, so it never goes backwards across restarts.

Incoming: pymavlink's own check is not used. Its ``allow_unsigned_callback`` is also consulted
for frames whose signature *failed* (a forged command would be admitted if the callback only
looked at the message id), and it records a stream's timestamp before it compares the signature
(a forged frame with a far-future timestamp would then block the real sender). Instead the
receive codec has no key (it only strips the trailer) and :class:`SignatureVerifier` checks each
decoded frame: signature first, then the timestamp, and only a valid frame updates any state.
"""

from __future__ import annotations

import hashlib
import hmac
import os
import stat
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

KEY_LEN = 32
EPOCH_2015_UNIX_S = 1420070400  # 2015-01-01 00:00:00 UTC
TICKS_PER_S = 100_000  # 10 us units
STALE_WINDOW_S = 60.0
"""A signed frame older than (our clock or the newest accepted timestamp) minus this is stale;
the window the MAVLink spec suggests for a new stream (one minute)."""
IFLAG_SIGNED = 0x01
SIGNATURE_LEN = 13

# verdicts (also the counter kinds)
UNSIGNED = "signing_unsigned"
BAD_SIGNATURE = "signing_bad_signature"
REPLAY = "signing_replay"
STALE = "signing_stale"


class SigningKeyError(ValueError):
    """A signing key file that cannot be used, explained."""


def timestamp_now(unix_s: float | None = None) -> int:
    """Signing timestamp of ``unix_s`` (default: now) [10 us since 2015-01-01]."""
    t = time.time() if unix_s is None else unix_s
    return max(0, int((t - EPOCH_2015_UNIX_S) * TICKS_PER_S))


def parse_key(data: bytes, source: str = "key") -> bytes:
    """The 32-byte key in ``data``: 64 hex digits (surrounding whitespace allowed) or 32 raw
    bytes. Raises SigningKeyError otherwise."""
    text = data.strip()
    if len(text) == 2 * KEY_LEN:
        try:
            return bytes.fromhex(text.decode("ascii"))
        except (UnicodeDecodeError, ValueError):
            pass
    if len(data) == KEY_LEN:
        return bytes(data)
    raise SigningKeyError(
        f"{source}: a signing key must be 64 hex digits or 32 raw bytes, got {len(data)} bytes"
    )


def load_key(path: str | os.PathLike[str]) -> bytes:
    """Read a key file (see ``parse_key``). Refuses a file readable by group or others
    (chmod 600), like ssh does with private keys."""
    p = Path(path)
    try:
        st = p.stat()
        data = p.read_bytes()
    except OSError as exc:
        raise SigningKeyError(f"signing key {p}: cannot read: {exc.strerror or exc}") from None
    if not stat.S_ISREG(st.st_mode):
        raise SigningKeyError(f"signing key {p}: not a regular file")
    if st.st_mode & 0o077:
        raise SigningKeyError(
            f"signing key {p}: permissions {stat.S_IMODE(st.st_mode):03o} are too open "
            f"(readable by others); run: chmod 600 {p}"
        )
    return parse_key(data, f"signing key {p}")


def signature_of(key: bytes, frame_without_sig: bytes | bytearray) -> bytes:
    """The 6-byte signature of a frame (everything up to and including the timestamp)."""
    return hashlib.sha256(bytes(key) + bytes(frame_without_sig)).digest()[:6]


def enable_outgoing(codec: Any, key: bytes, link_id: int) -> None:
    """Make a pymavlink ``MAVLink`` codec sign every frame it packs (receive checks stay off:
    use a separate codec without a key for parsing)."""
    if len(key) != KEY_LEN:
        raise ValueError(f"signing key must be {KEY_LEN} bytes")
    if not 0 <= link_id <= 255:
        raise ValueError("link_id must be in 0..255")
    codec.signing.secret_key = bytes(key)
    codec.signing.link_id = link_id
    codec.signing.sign_outgoing = True
    codec.signing.timestamp = timestamp_now()


def advance_outgoing(codec: Any) -> None:
    """Before a send: the codec's timestamp is at least the wall clock (pymavlink adds 1/frame)."""
    now = timestamp_now()
    if codec.signing.timestamp < now:
        codec.signing.timestamp = now


def frame_signature_fields(msg: Any) -> tuple[int, int] | None:
    """(link id, timestamp) of a decoded message's trailer, or None if it is not signed."""
    hdr = getattr(msg, "_header", None)
    buf = getattr(msg, "_msgbuf", None)
    if hdr is None or buf is None or not (hdr.incompat_flags & IFLAG_SIGNED):
        return None
    if len(buf) < SIGNATURE_LEN + 12:
        return None
    return buf[-13], int.from_bytes(bytes(buf[-12:-6]), "little")


class SignatureVerifier:
    """Checks decoded frames against one key: signature, then timestamp rising per
    (sysid, compid, link id), then staleness (older than max(clock, newest accepted) minus
    ``window_s``). Only a frame that passes all three updates the state."""

    def __init__(
        self,
        key: bytes,
        window_s: float = STALE_WINDOW_S,
        clock: Callable[[], float] = time.time,
    ) -> None:
        if len(key) != KEY_LEN:
            raise ValueError(f"signing key must be {KEY_LEN} bytes")
        self._key = bytes(key)
        self._window = int(window_s * TICKS_PER_S)
        self._clock = clock
        self._streams: dict[tuple[int, int, int], int] = {}
        self._newest = 0

    def check(self, msg: Any) -> str | None:
        """None if ``msg`` is validly signed and fresh, else the verdict (UNSIGNED,
        BAD_SIGNATURE, REPLAY or STALE)."""
        fields = frame_signature_fields(msg)
        if fields is None:
            return UNSIGNED
        link_id, ts = fields
        buf = bytes(msg._msgbuf)
        if not hmac.compare_digest(signature_of(self._key, buf[:-6]), buf[-6:]):
            return BAD_SIGNATURE
        stream = (msg.get_srcSystem(), msg.get_srcComponent(), link_id)
        last = self._streams.get(stream)
        if last is not None and ts <= last:
            return REPLAY
        if ts < max(timestamp_now(self._clock()), self._newest) - self._window:
            return STALE
        self._streams[stream] = ts
        self._newest = max(self._newest, ts)
        return None


UNSIGNED_ALLOWED = frozenset(
    {
        "HEARTBEAT",
        "PARAM_REQUEST_LIST",
        "PARAM_REQUEST_READ",
        "MISSION_REQUEST_LIST",
        "MISSION_ACK",
        "TIMESYNC",
    }
)
"""What a vehicle with a key accepts unsigned: the read-only requests a GCS without the key needs
to show the vehicle (heartbeat, parameter download, mission download answered with count 0,
time sync). Everything else must be validly signed (default deny); in particular COMMAND_LONG /
COMMAND_INT (so also MAV_CMD_REQUEST_MESSAGE), PARAM_SET, SET_MODE, SET_ATTITUDE_TARGET and
every MISSION_* write. A frame whose signature is present but wrong is rejected whatever it is."""

MISSION_WRITES = frozenset(
    {
        "MISSION_COUNT",
        "MISSION_ITEM",
        "MISSION_ITEM_INT",
        "MISSION_CLEAR_ALL",
        "MISSION_SET_CURRENT",
        "MISSION_WRITE_PARTIAL_LIST",
    }
)


def denial_reply(msg: Any) -> Any | None:
    """The protocol's refusal of a rejected message, if it has one: COMMAND_ACK DENIED for
    COMMAND_LONG/INT, MISSION_ACK DENIED for mission writes; None otherwise (STATUSTEXT only)."""
    from pymavlink.dialects.v20 import common as mavlink

    t = msg.get_type()
    if t in ("COMMAND_LONG", "COMMAND_INT"):
        return mavlink.MAVLink_command_ack_message(
            msg.command,
            mavlink.MAV_RESULT_DENIED,
            0,
            0,
            msg.get_srcSystem(),
            msg.get_srcComponent(),
        )
    if t in MISSION_WRITES:
        return mavlink.MAVLink_mission_ack_message(
            msg.get_srcSystem(),
            msg.get_srcComponent(),
            mavlink.MAV_MISSION_DENIED,
            getattr(msg, "mission_type", 0),
        )
    return None
