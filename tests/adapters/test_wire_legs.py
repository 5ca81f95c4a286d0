"""Payload v2 (the sender's formation leg) beside v1: docs/zenoh.md."""

from __future__ import annotations

import struct

import numpy as np
import pytest

from mavformation.adapters.zenoh import wire
from mavformation.adapters.zenoh.wire import PayloadError, PayloadReason, decode_state, encode_state
from mavformation.agent.ports import NeighbourState


def state(leg: int = 0, settled: bool = False) -> NeighbourState:
    return NeighbourState(
        3, 12.5, np.array([1.0, 2.0, 3.0]), np.array([0.1, -0.2, 0.0]), 41, leg, settled
    )


def test_leg_zero_not_settled_is_sent_as_v1() -> None:
    buf = encode_state(state())
    assert len(buf) == wire.PAYLOAD_V1_SIZE and buf[2] == 1
    back = decode_state(buf)
    assert (back.leg_index, back.leg_settled) == (0, False)


@pytest.mark.parametrize(("leg", "settled"), [(0, True), (1, False), (3, True), (65535, True)])
def test_v2_round_trip(leg: int, settled: bool) -> None:
    buf = encode_state(state(leg, settled))
    assert len(buf) == wire.PAYLOAD_V2_SIZE == 69 and buf[2] == wire.VERSION_V2 == 2
    back = decode_state(buf)
    assert (back.leg_index, back.leg_settled, back.seq, back.vehicle_id) == (leg, settled, 41, 3)
    assert back.pos_enu_m.tolist() == [1.0, 2.0, 3.0]
    # v2 begins with v1's 66 bytes (version byte aside)
    assert buf[3:66] == encode_state(state())[3:66]


def test_v2_unused_flag_bits_are_ignored() -> None:
    buf = bytearray(encode_state(state(2, False)))
    buf[68] = 0xFE
    assert decode_state(bytes(buf)).leg_settled is False
    buf[68] = 0xFF
    assert decode_state(bytes(buf)).leg_settled is True


def test_v2_lengths_and_v1_length_with_version_2() -> None:
    v2 = encode_state(state(1, True))
    for buf, reason in (
        (v2[:-1], PayloadReason.SHORT),
        (v2 + b"\x00", PayloadReason.LONG),
        (v2[:66], PayloadReason.SHORT),  # a v1-sized body labelled v2
        (encode_state(state()) + b"\x01\x00\x01", PayloadReason.LONG),  # v2's tail on v1
    ):
        with pytest.raises(PayloadError) as err:
            decode_state(buf)
        assert err.value.reason is reason


def test_leg_index_out_of_range_is_refused() -> None:
    with pytest.raises(ValueError, match="leg_index"):
        encode_state(state(65536, True))
    assert struct.calcsize("<2sBBHId3d3dHB") == wire.PAYLOAD_V2_SIZE
