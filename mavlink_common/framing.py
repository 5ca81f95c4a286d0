"""MAVLink 2 frames out of a link's chunks, with every bad frame classified (one rule for both
the vehicles and the agents).

A datagram (UDP) holds whole frames: bytes left in the parser at its end are a truncated frame
and are dropped. A stream (TCP, serial) keeps them for the next chunk.
"""

from __future__ import annotations

from typing import Any

from pymavlink.dialects.v20 import common as mavlink

from mavlink_common.frame_codec import split_datagram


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


class FrameParser:
    """A receive codec (robust parsing, no key: signatures are checked by the caller)."""

    def __init__(self, sysid: int, compid: int, datagram: bool) -> None:
        self.codec = mavlink.MAVLink(None, sysid, compid)
        self.codec.robust_parsing = True
        self._datagram = datagram

    def parse(self, data: bytes) -> tuple[list[Any], list[tuple[str, str]]]:
        """The valid messages in ``data`` and the bad ones as (kind, detail). A datagram of whole
        MAVLink 2 frames is cut and decoded by mavlink_common/frame_codec.py (the messages
        pymavlink's parser gives, faster); anything else goes through pymavlink's parser."""
        if self._datagram and self.codec.buf_len() == 0:
            msgs = split_datagram(self.codec, data)
            if msgs is not None:
                return self._sorted(msgs, [])
        return self.parse_slow(data)

    def parse_slow(self, data: bytes) -> tuple[list[Any], list[tuple[str, str]]]:
        """``parse`` through pymavlink's byte-stream parser only."""
        bad: list[tuple[str, str]] = []
        codec = self.codec
        try:
            msgs = codec.parse_buffer(data) or []
        except Exception as exc:  # robust_parsing should prevent it; never crash on input
            msgs = []
            bad.append(("parse_error", str(exc)))
        leftover = codec.buf_len()
        if leftover and self._datagram:
            bad.append(("truncated_frame", f"{leftover} bytes of an incomplete frame dropped"))
            codec.buf, codec.buf_index = bytearray(), 0
            codec.expected_length = mavlink.HEADER_LEN_V1 + 2
        return self._sorted(msgs, bad)

    @staticmethod
    def _sorted(
        msgs: list[Any], bad: list[tuple[str, str]]
    ) -> tuple[list[Any], list[tuple[str, str]]]:
        good = []
        for m in msgs:
            kind = classify_bad(m)
            if kind is None:
                good.append(m)
            else:
                bad.append((kind, str(getattr(m, "reason", m.get_type()))))
        return good, bad
