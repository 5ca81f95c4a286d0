"""Payload v1 codec and key space (mavformation/adapters/zenoh/wire.py): exact round trips, every
reject reason."""

from __future__ import annotations

import math
import struct
import subprocess
import sys

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from mavformation.adapters.zenoh import wire
from mavformation.adapters.zenoh.wire import PayloadError, PayloadReason, decode_state, encode_state
from mavformation.agent.ports import NeighbourState

finite = st.floats(allow_nan=False, allow_infinity=False)
ids = st.integers(min_value=1, max_value=wire.MAX_VEHICLE_ID)
seqs = st.integers(min_value=0, max_value=wire.MAX_SEQ)


def make_state(
    vid: int = 2, seq: int = 7, t_s: float = 1.25, pos=(1.0, 2.0, 3.0), vel=(0.5, -0.5, 0.0)
) -> NeighbourState:
    return NeighbourState(
        vehicle_id=vid,
        t_s=t_s,
        pos_enu_m=np.array(pos, dtype=np.float64),
        vel_enu_m_s=np.array(vel, dtype=np.float64),
        seq=seq,
    )


def reason_of(buf: bytes) -> PayloadReason:
    with pytest.raises(PayloadError) as info:
        decode_state(buf)
    return info.value.reason


def test_layout_is_the_documented_table() -> None:
    buf = encode_state(make_state(vid=0x0102, seq=0x03040506))
    assert len(buf) == wire.PAYLOAD_V1_SIZE == 66
    assert buf[0:2] == b"MF" and buf[2] == 1 and buf[3] == 0
    assert buf[4:6] == b"\x02\x01"  # u16 little-endian
    assert buf[6:10] == b"\x06\x05\x04\x03"  # u32 little-endian
    assert struct.unpack_from("<d", buf, 10)[0] == 1.25
    assert struct.unpack_from("<3d", buf, 18) == (1.0, 2.0, 3.0)
    assert struct.unpack_from("<3d", buf, 42) == (0.5, -0.5, 0.0)


@given(
    vid=ids,
    seq=seqs,
    t_s=finite,
    pos=st.tuples(finite, finite, finite),
    vel=st.tuples(finite, finite, finite),
)
def test_round_trip_is_exact(vid: int, seq: int, t_s: float, pos, vel) -> None:
    state = make_state(vid, seq, t_s, pos, vel)
    back = decode_state(encode_state(state))
    assert (back.vehicle_id, back.seq) == (vid, seq)
    assert struct.pack("<d", back.t_s) == struct.pack("<d", t_s)  # bit-exact, -0.0 included
    assert back.pos_enu_m.tobytes() == state.pos_enu_m.tobytes()
    assert back.vel_enu_m_s.tobytes() == state.vel_enu_m_s.tobytes()
    assert not back.pos_enu_m.flags.writeable and not back.vel_enu_m_s.flags.writeable


def test_each_reason() -> None:
    good = encode_state(make_state())
    assert reason_of(b"") is PayloadReason.SHORT
    assert reason_of(good[:3]) is PayloadReason.SHORT
    assert reason_of(good[:-1]) is PayloadReason.SHORT
    assert reason_of(good + b"\x00") is PayloadReason.LONG
    assert reason_of(b"XY" + good[2:]) is PayloadReason.MAGIC
    assert reason_of(good[:2] + bytes([wire.VERSION + 1]) + good[3:]) is PayloadReason.VERSION
    assert reason_of(good[:2] + b"\x00" + good[3:]) is PayloadReason.VERSION
    assert reason_of(good[:4] + b"\x00\x00" + good[6:]) is PayloadReason.BAD_ID
    for offset in (10, 18, 26, 34, 42, 50, 58):
        for bad in (math.nan, math.inf, -math.inf):
            buf = good[:offset] + struct.pack("<d", bad) + good[offset + 8 :]
            assert reason_of(buf) is PayloadReason.NON_FINITE, offset
    assert set(PayloadReason) == {
        "short",
        "long",
        "magic",
        "version",
        "non_finite",
        "bad_id",
        "plan",
    }


def test_reserved_flags_are_ignored() -> None:
    good = encode_state(make_state())
    assert decode_state(good[:3] + b"\xff" + good[4:]).seq == 7


def test_a_future_version_is_rejected_before_its_length() -> None:
    future = b"MF" + bytes([wire.VERSION + 1]) + b"\x00" + bytes(300)  # "version", not "long"
    assert reason_of(future) is PayloadReason.VERSION


@pytest.mark.parametrize(
    "kwargs",
    [
        {"vid": 0},
        {"vid": 65536},
        {"seq": -1},
        {"seq": 2**32},
        {"t_s": math.nan},
        {"pos": (0.0, math.inf, 0.0)},
        {"vel": (0.0, 0.0)},
    ],
)
def test_encode_refuses_what_it_cannot_carry(kwargs) -> None:
    with pytest.raises(ValueError):
        encode_state(make_state(**kwargs))


@given(st.binary(max_size=200))
def test_random_bytes_only_raise_payload_error(buf: bytes) -> None:
    try:
        state = decode_state(buf)
    except PayloadError:
        return
    n_plan = 0 if state.plan_enu_m is None else state.plan_enu_m.shape[0]
    assert len(buf) == wire.payload_size(buf[2], n_plan) and 1 <= state.vehicle_id


@given(
    st.lists(
        st.tuples(st.integers(0, wire.PAYLOAD_V1_SIZE - 1), st.integers(0, 255)),
        min_size=1,
        max_size=8,
    ),
    st.integers(-3, 3),
)
def test_mutated_payloads_only_raise_payload_error(edits, resize: int) -> None:
    buf = bytearray(encode_state(make_state()))
    for offset, value in edits:
        buf[offset] = value
    if resize < 0:
        del buf[resize:]
    else:
        buf.extend(bytes(resize))
    try:
        state = decode_state(bytes(buf))
    except PayloadError:
        return
    assert all(map(math.isfinite, (state.t_s, *state.pos_enu_m, *state.vel_enu_m_s)))


def test_keys() -> None:
    assert wire.state_key("lab-1", 3) == "mavformation/lab-1/vehicles/3/state"
    assert wire.alive_key("lab_1", 3) == "mavformation/lab_1/vehicles/3/alive"
    assert wire.state_wildcard("s") == "mavformation/s/vehicles/*/state"
    assert wire.alive_wildcard("s") == "mavformation/s/vehicles/*/alive"
    for bad in ("", "a/b", "a*", "a b", "é", "**"):
        with pytest.raises(ValueError):
            wire.validate_swarm(bad)
    with pytest.raises(ValueError):
        wire.state_key("s", 0)


@pytest.mark.parametrize(
    ("key", "expected"),
    [
        ("mavformation/s/vehicles/12/state", 12),
        ("mavformation/s/vehicles/65535/state", 65535),
        ("mavformation/s/vehicles/012/state", None),
        ("mavformation/s/vehicles/0/state", None),
        ("mavformation/s/vehicles/65536/state", None),
        ("mavformation/s/vehicles/+1/state", None),
        ("mavformation/s/vehicles/x/state", None),
        ("mavformation/s/vehicles/1/alive", None),
        ("mavformation/t/vehicles/1/state", None),
        ("mavformation/s/vehicles/1/state/extra", None),
        ("mavformation/s/vehicles/١/state", None),  # non-ASCII digit
    ],
)
def test_vehicle_id_from_key(key: str, expected: int | None) -> None:
    assert wire.vehicle_id_from_key(key, "s", "state") == expected


def test_wire_does_not_import_zenoh() -> None:
    code = "import sys, mavformation.adapters.zenoh.wire; sys.exit('zenoh' in sys.modules)"
    assert subprocess.run([sys.executable, "-c", code], check=False).returncode == 0


def test_decode_keyed_is_the_bus_checks_in_order() -> None:
    """A host decodes a sample once for its buses (agent/host.py): the state, or the reason the
    bus itself would count (key, then payload, then sender against key)."""
    payload, key = encode_state(make_state(vid=7)), wire.state_key("sw", 7)
    got, want = wire.decode_keyed(key, payload, "sw"), decode_state(payload)
    assert isinstance(got, NeighbourState) and encode_state(got) == encode_state(want)
    assert (got.vehicle_id, got.seq, got.t_s) == (want.vehicle_id, want.seq, want.t_s)
    assert wire.decode_keyed(wire.state_key("other", 7), payload, "sw")[0] == wire.BAD_KEY
    assert wire.decode_keyed(key, payload[:5], "sw")[0] == PayloadReason.SHORT.value
    assert wire.decode_keyed(wire.state_key("sw", 8), payload, "sw")[0] == wire.KEY_MISMATCH
    assert wire.decode_keyed("junk", b"", "sw")[0] == wire.BAD_KEY  # the key first
