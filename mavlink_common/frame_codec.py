"""MAVLink 2 frames decoded and packed from per-message tables built once: the messages and bytes
of pymavlink's generated ``common`` codec, without its per-call lookups.

pymavlink's ``MAVLink.decode`` re-derives for every frame what depends only on the message id
(the class, its CRC extra, its field order and arrays), and ``parse_buffer`` feeds a datagram
through a byte-stream state machine one call per frame. A datagram (UDP) holds whole frames, so
``split_datagram`` cuts it at the frames' own lengths and ``decode_v2`` decodes each with the
message's table: the same checks in the same order (length, known id, CRC with the CRC extra),
the same errors (``MAVError`` with pymavlink's text, which the robust parser turns into
BAD_DATA), and the same message object (its class called with the same field values; header,
payload, CRC and buffer set as pymavlink sets them). Anything else (MAVLink 1, a frame cut
short, bytes between frames, unknown incompat flags) is left to pymavlink: ``split_datagram``
returns None. ``pack_v2`` packs an unsigned MAVLink 2 frame as ``MAVLink_message.pack`` does;
``pack_next`` is a sender's next frame, signed or not (both MAVLink endpoints send with it).
tests/shared/test_frame_codec.py checks them against pymavlink on every message of the dialect.
"""

from __future__ import annotations

import inspect
import struct
from typing import Any

from pymavlink.dialects.v20 import common as mavlink

from mavlink_common import signing

# the C CRC pymavlink itself uses when fastcrc is installed (its x25crc_fast), else None
_MCRF4XX: Any = getattr(mavlink, "mcrf4xx", None)
MAGIC_V2 = mavlink.PROTOCOL_MARKER_V2
HEADER_V2 = 10
SIGNED = mavlink.MAVLINK_IFLAG_SIGNED
SIGNATURE_LEN = mavlink.MAVLINK_SIGNATURE_BLOCK_LEN
_HEADER = struct.Struct("<cBBBBBBHB")  # pymavlink's mav20_unpacker
_HEADER_PACK = struct.Struct("<BBBBBBBHB")
_CRC = struct.Struct("<H")


def crc16(buf: bytes | bytearray) -> int:
    """X.25 / CRC-16/MCRF4XX of ``buf`` (MAVLink's checksum)."""
    if _MCRF4XX is not None:
        return int(_MCRF4XX(bytes(buf), 0xFFFF))
    return int(mavlink.x25crc(buf).crc)


class _Table:
    """What decoding and packing one message id needs, derived once from its class."""

    __slots__ = (
        "cls",
        "crc_extra",
        "size",
        "unpack",
        "build",
        "wire",
        "payload",
    )

    def __init__(self, cls: Any) -> None:
        self.cls = cls
        self.crc_extra = bytes([cls.crc_extra])
        self.size = cls.unpacker.size
        self.unpack = cls.unpacker.unpack
        lengths, items = list(cls.lengths), struct_items(cls.unpacker.format)
        # the message from the unpacked wire tuple w, as pymavlink's decode builds it: the
        # fields in the class's argument order, an array as a list, a char[] (one bytes item)
        # without its trailing NULs; compiled once from the class's layout
        args = []
        for o in cls.orders:
            tip, n = sum(lengths[:o]), lengths[o]
            if items[tip][-1] in "sc":
                args.append(f"w[{tip}].rstrip(b'\\x00')")
            else:
                args.append(f"w[{tip}]" if n == 1 else f"list(w[{tip}:{tip + n}])")
        self.build = eval(f"lambda w: cls({', '.join(args)})", {"cls": cls})
        # (field, elements spread or 0) in wire order; a char[] goes as one bytes item
        wire, k = [], 0
        for name, n in zip(cls.ordered_fieldnames, cls.array_lengths, strict=True):
            spread = n if n and not items[k].endswith("s") else 0
            wire.append((name, spread))
            k += spread or 1
        self.wire = tuple(wire)
        # fields a class keeps as given under ``_<name>_raw`` (and decoded under ``<name>``),
        # read from its generated __init__ (pymavlink ships its sources)
        src = inspect.getsource(cls.__init__)
        raw = {n: f"_{n}_raw" for n in cls.fieldnames if f"self._{n}_raw = " in src}
        # the payload as the class's generated pack() builds it: one struct call on the fields
        # in wire order, arrays spread (compiled once from the field names)
        args = []
        for name, n in self.wire:
            key = repr(raw.get(name, name))
            args += [f"d[{key}][{i}]" for i in range(n)] if n else [f"d[{key}]"]
        self.payload = eval(f"lambda d: pack({', '.join(args)})", {"pack": cls.unpacker.pack})


def struct_items(fmt: str) -> list[str]:
    """The items of a struct format ("<Ifff4f50s" -> ["I", "f", "f", "f", "f" x 4, "50s"])."""
    out, count = [], ""
    for c in fmt.lstrip("<>=!@"):
        if c.isdigit():
            count += c
        elif c == "s":
            out.append(f"{count}s")
            count = ""
        else:
            out += [c] * int(count or 1)
            count = ""
    return out


_TABLES: dict[int, _Table] = {}  # by message id (decoding)
_BY_CLASS: dict[type, _Table] = {}  # by class (packing)


def _table(msg_id: int) -> _Table | None:
    t = _TABLES.get(msg_id)
    if t is None:
        cls = mavlink.mavlink_map.get(msg_id)
        if cls is None:
            return None
        t = _TABLES[msg_id] = _Table(cls)
    return t


def decode_v2(codec: Any, msgbuf: bytearray) -> Any:
    """``codec.decode(msgbuf)`` for one whole MAVLink 2 frame, on a codec without a signing key
    (a receive codec: signatures are checked by the caller, mavlink_common/signing.py)."""
    try:
        magic, mlen, iflags, cflags, seq, src, comp, id_lo, id_hi = _HEADER.unpack_from(msgbuf)
    except struct.error as emsg:
        raise mavlink.MAVError(f"Unable to unpack MAVLink header: {emsg}") from None
    msg_id = id_lo | (id_hi << 16)
    sig_len = SIGNATURE_LEN if iflags & SIGNED else 0
    if ord(magic) != MAGIC_V2:
        raise mavlink.MAVError(f"invalid MAVLink prefix '{hex(ord(magic))}'")
    n = len(msgbuf)
    if mlen != n - (HEADER_V2 + 2 + sig_len):
        raise mavlink.MAVError(
            f"invalid MAVLink message length. Got {n - (HEADER_V2 + 2 + sig_len)} expected "
            f"{mlen}, msgId={msg_id} headerlen={HEADER_V2}"
        )
    t = _table(msg_id)
    if t is None:
        return mavlink.MAVLink_unknown(msg_id, msgbuf)
    end = n - 2 - sig_len
    crc = msgbuf[end] | (msgbuf[end + 1] << 8)
    crc2 = crc16(bytes(msgbuf[1:end]) + t.crc_extra)
    if crc != crc2 and not mavlink.MAVLINK_IGNORE_CRC:
        raise mavlink.MAVError(
            f"invalid MAVLink CRC in msgID {msg_id} 0x{crc:04x} should be 0x{crc2:04x}"
        )
    if sig_len:
        codec.signing.sig_count += 1
    payload = bytes(msgbuf[HEADER_V2:end])
    if len(payload) < t.size:  # MAVLink 2 strips trailing zeros: pad them back
        payload += bytes(t.size - len(payload))
    try:
        w = t.unpack(payload[: t.size])
    except struct.error as emsg:  # pragma: no cover - the length is checked above
        raise mavlink.MAVError(f"Unable to unpack MAVLink payload: {emsg}") from None
    try:
        m = t.build(w)
    except Exception as emsg:
        raise mavlink.MAVError(
            f"Unable to instantiate MAVLink message of type {t.cls} : {emsg}"
        ) from None
    m._signed = False
    m._msgbuf = msgbuf
    m._payload = msgbuf[6:end]
    m._crc = crc
    m._header = mavlink.MAVLink_header(msg_id, iflags, cflags, mlen, seq, src, comp)
    return m


def split_datagram(codec: Any, data: bytes) -> list[Any] | None:
    """Every frame of a datagram made only of whole MAVLink 2 frames, decoded (a frame that does
    not decode becomes BAD_DATA with pymavlink's reason, as its robust parser makes it); None
    when the datagram is anything else (then pymavlink's parser must see it)."""
    out: list[Any] = []
    i, n = 0, len(data)
    while i < n:
        if data[i] != MAGIC_V2 or i + 3 > n or data[i + 2] & ~SIGNED:
            return None
        end = i + HEADER_V2 + 2 + data[i + 1] + (SIGNATURE_LEN if data[i + 2] & SIGNED else 0)
        if end > n:
            return None
        frame = bytearray(data[i:end])
        try:
            out.append(decode_v2(codec, frame))
        except mavlink.MAVError as reason:
            out.append(mavlink.MAVLink_bad_data(frame, reason.message))
        i = end
    return out


def pack_v2(msg: Any, seq: int, src: int, comp: int) -> bytes:
    """``msg.pack(codec)`` of an unsigned MAVLink 2 codec at sequence ``seq`` (the same bytes,
    and the same header, payload, CRC and buffer left on ``msg``)."""
    t = _BY_CLASS.get(type(msg))
    if t is None:
        t = _BY_CLASS[type(msg)] = _Table(type(msg))
    full = t.payload(msg.__dict__)
    plen = len(full)
    while plen > 1 and full[plen - 1] == 0:  # MAVLink 2 strips trailing zeros
        plen -= 1
    payload = full[:plen]
    msg_id = t.cls.id  # the class's (a message may have a field named "id")
    header = _HEADER_PACK.pack(MAGIC_V2, plen, 0, 0, seq, src, comp, msg_id & 0xFFFF, msg_id >> 16)
    crc = crc16(header[1:] + payload + t.crc_extra)
    buf = bytearray(header + payload + _CRC.pack(crc))
    msg._payload = payload
    msg._header = mavlink.MAVLink_header(msg_id, 0, 0, plen, seq, src, comp)
    msg._msgbuf = buf
    msg._crc = crc
    return bytes(buf)


def pack_next(codec: Any, msg: Any, signed: bool) -> bytes:
    """The next frame of ``codec``'s stream, as ``codec.send`` packs it (without writing it):
    ``msg`` at the codec's sequence number, which then moves on. ``signed`` (a codec signing
    with mavlink_common/signing.py's ``enable_outgoing``): the signature's timestamp brought up to
    the wall clock first, then pymavlink's pack and sign; unsigned: ``pack_v2``, the same bytes
    with fewer lookups. A pack that raises (a field out of its wire range) leaves the sequence."""
    if signed:
        signing.advance_outgoing(codec)
        buf = bytes(msg.pack(codec))
    else:
        buf = pack_v2(msg, codec.seq, codec.srcSystem, codec.srcComponent)
    codec.seq = (codec.seq + 1) % 256
    return buf
