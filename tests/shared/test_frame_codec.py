"""mavlink_common/frame_codec.py against pymavlink's generated codec, on every message of the
dialect: the same bytes packed, the same messages decoded, the same errors for bad frames, and
the same messages and BAD_DATA out of whole datagrams as pymavlink's robust parser."""

from __future__ import annotations

import random
import struct
from typing import Any

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from pymavlink.dialects.v20 import common as mavlink

from mavlink_common import frame_codec, signing
from mavlink_common.framing import FrameParser

_INT = {"int8_t": (-128, 127), "uint8_t": (0, 255), "int16_t": (-(2**15), 2**15 - 1),
        "uint16_t": (0, 2**16 - 1), "int32_t": (-(2**31), 2**31 - 1), "uint32_t": (0, 2**32 - 1),
        "int64_t": (-(2**63), 2**63 - 1), "uint64_t": (0, 2**64 - 1),
        "uint8_t_mavlink_version": (0, 255)}  # fmt: skip
CLASSES = sorted(mavlink.mavlink_map.values(), key=lambda c: c.id)


def _value(rng: random.Random, ftype: str, n: int, zeros: bool) -> Any:
    def one() -> Any:
        if zeros and rng.random() < 0.5:
            return 0
        if ftype in ("float", "double"):
            x = rng.uniform(-1e6, 1e6)
            return struct.unpack("<f", struct.pack("<f", x))[0] if ftype == "float" else x
        lo, hi = _INT[ftype]
        return rng.randint(lo, hi)

    if ftype == "char":
        k = rng.randint(0, n)
        return bytes(rng.randint(32, 126) for _ in range(k))
    return [one() for _ in range(n)] if n else one()


def _args(cls: Any, rng: random.Random, zeros: bool = False) -> list[Any]:
    types = dict(zip(cls.fieldnames, cls.fieldtypes, strict=True))
    lengths = dict(zip(cls.ordered_fieldnames, cls.array_lengths, strict=True))
    return [_value(rng, types[f], lengths[f], zeros) for f in cls.fieldnames]


def _message(cls: Any, rng: random.Random, zeros: bool = False) -> Any:
    return cls(*_args(cls, rng, zeros))


def _same(a: Any, b: Any) -> None:
    da, db = dict(vars(a)), dict(vars(b))
    ha, hb = vars(da.pop("_header")), vars(db.pop("_header"))
    assert ha == hb
    assert da == db
    assert type(a) is type(b)


@pytest.mark.parametrize("zeros", [False, True])
def test_every_message_packs_and_decodes_as_pymavlink_does(zeros: bool) -> None:
    rng = random.Random(12 + zeros)
    tx = mavlink.MAVLink(None, 7, 42)
    rx = mavlink.MAVLink(None, 245, 190)
    for cls in CLASSES:
        for _ in range(3):
            args = _args(cls, rng, zeros)
            msg, twin = cls(*args), cls(*args)
            tx.seq = rng.randint(0, 255)
            ref = bytes(msg.pack(tx))
            assert frame_codec.pack_v2(twin, tx.seq, 7, 42) == ref, cls.msgname
            _same(twin, msg)
            _same(frame_codec.decode_v2(rx, bytearray(ref)), rx.decode(bytearray(ref)))


class _Wire:
    """The file a pymavlink codec writes its frames to."""

    def __init__(self) -> None:
        self.frames: list[bytes] = []

    def write(self, buf: bytes) -> None:
        self.frames.append(bytes(buf))


@pytest.mark.parametrize("signed", [False, True])
def test_pack_next_is_what_codec_send_writes(signed: bool) -> None:
    """Both endpoints' sends (agent transport, sim-vehicles endpoint): the bytes pymavlink's
    ``send`` writes, signed or not, and the same sequence (wrapping at 256)."""
    rng = random.Random(5 + signed)
    wire = _Wire()
    ref = mavlink.MAVLink(wire, 7, 42)
    ours = mavlink.MAVLink(None, 7, 42)
    if signed:
        key = bytes(range(32))
        # one instant ahead of the wall clock: advance_outgoing leaves it, both sign the same
        # timestamps (read once: two reads can fall in different 10 us ticks)
        ahead = signing.timestamp_now() + 10**9
        for c in (ref, ours):
            signing.enable_outgoing(c, key, 3)
            c.signing.timestamp = ahead
    ref.seq = ours.seq = 250
    for i, cls in enumerate(CLASSES):
        args = _args(cls, rng)
        ref.send(cls(*args))
        assert frame_codec.pack_next(ours, cls(*args), signed) == wire.frames[-1], cls.msgname
        assert ours.seq == ref.seq == (251 + i) % 256
        assert bool(wire.frames[-1][2] & frame_codec.SIGNED) is signed
    assert ours.signing.timestamp == ref.signing.timestamp


def _error(fn: Any, frame: bytearray) -> str:
    with pytest.raises(mavlink.MAVError) as e:
        fn(frame)
    return str(e.value.message)


def test_bad_frames_raise_pymavlink_s_errors() -> None:
    tx, rx = mavlink.MAVLink(None, 1, 1), mavlink.MAVLink(None, 245, 190)
    good = bytearray(mavlink.MAVLink_local_position_ned_message(1, 2, 3, 4, 5, 6, 7).pack(tx))
    bad_crc = bytearray(good)
    bad_crc[-1] ^= 0xFF
    bad_len = bytearray(good[:-3])
    unknown = bytearray(good)
    unknown[7:10] = b"\xff\xff\x00"
    for frame in (bad_crc, bad_len):
        assert _error(lambda f: frame_codec.decode_v2(rx, f), bytearray(frame)) == _error(
            rx.decode, bytearray(frame)
        )
    _same(frame_codec.decode_v2(rx, bytearray(unknown)), rx.decode(bytearray(unknown)))


def _frames(rng: random.Random, k: int) -> list[bytes]:
    tx = mavlink.MAVLink(None, 1, 1)
    return [bytes(_message(rng.choice(CLASSES), rng).pack(tx)) for _ in range(k)]


@settings(max_examples=150, deadline=None)
@given(
    seed=st.integers(0, 2**31),
    k=st.integers(1, 4),
    cut=st.one_of(st.none(), st.integers(0, 400)),
    flip=st.one_of(st.none(), st.integers(0, 400)),
    junk=st.binary(max_size=3),
)
def test_a_datagram_gives_what_pymavlink_s_robust_parser_gives(
    seed: int, k: int, cut: int | None, flip: int | None, junk: bytes
) -> None:
    rng = random.Random(seed)
    data = bytearray(b"".join(_frames(rng, k)) + junk)
    if cut is not None:
        data = data[: cut % (len(data) + 1)]
    if flip is not None and data:
        data[flip % len(data)] ^= 1 << rng.randint(0, 7)
    slow = FrameParser(245, 190, datagram=True)
    slow_msgs, slow_bad = slow.parse_slow(bytes(data))
    fast = FrameParser(245, 190, datagram=True)
    fast_msgs, fast_bad = fast.parse(bytes(data))
    assert fast_bad == slow_bad
    assert len(fast_msgs) == len(slow_msgs)
    for a, b in zip(fast_msgs, slow_msgs, strict=True):
        _same(a, b)
