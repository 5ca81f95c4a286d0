"""Target 3: the Zenoh state payload. ``wire.decode_state`` on generated and mutated bytes raises
only PayloadError (and a decoded state is finite and re-encodes to the same bytes but the
ignored flags); and the bus accept path on a real zenoh session (127.0.0.1): fuzzed puts on
``mavformation/<swarm>/vehicles/<id>/state`` and on odd keys that match the subscription; then
the bus still accepts a valid state and its counters add up (accepted + drops == received).
Not a repeat of tests/adapters/test_wire.py's random-bytes properties: here mutations start from
valid payloads (field-aware: boundary ids/seqs, NaN/inf/subnormal floats at each float slot)."""

from __future__ import annotations

import math
import struct
from collections.abc import Iterator
from typing import Any

import numpy as np
import pytest
import zenoh
from hypothesis import given
from hypothesis import strategies as st

from mavformation.adapters.zenoh import wire
from mavformation.adapters.zenoh.bus import COUNTER_NAMES, ZenohNeighbourBus
from mavformation.adapters.zenoh.config import ZenohSessionConfig, build_zenoh_config
from mavformation.agent.ports import NeighbourState, SimClock

from . import F64, MIN_CI_INPUTS, Tally, budget_s, fuzz_settings, mutate_bytes, run_rounds
from .conftest import free_block

SWARM = "fuzz"
OWN = 1
SENDERS = (2, 3, 65535)
BATCH = 25
FLOAT_OFFSETS = (10, 18, 26, 34, 42, 50, 58)


def valid(vid: int = 2, seq: int = 0, x: float = 0.0) -> bytes:
    return wire.encode_state(
        NeighbourState(vid, 0.0, np.array([x, 1.0, 2.0]), np.array([0.1, 0.0, -0.1]), seq)
    )


CORPUS = [valid(v, s, x) for v in (2, 3, 65535) for s, x in ((0, 0.0), (2**32 - 1, -1e300))]


def field_mutation(draw: st.DrawFn, buf: bytes) -> bytes:
    """Boundary values in a valid payload's fields (id, seq, version, flags, floats)."""
    b = bytearray(buf)
    for _ in range(draw(st.integers(1, 3))):
        slot = draw(st.sampled_from(["id", "seq", "version", "flags", "float", "float"]))
        if slot == "id":
            b[4:6] = struct.pack("<H", draw(st.sampled_from([0, 1, 2, 255, 256, 65535])))
        elif slot == "seq":
            b[6:10] = struct.pack("<I", draw(st.sampled_from([0, 1, 2**31, 2**32 - 1])))
        elif slot == "version":
            b[2] = draw(st.sampled_from([0, 1, 2, 255]))
        elif slot == "flags":
            b[3] = draw(st.integers(0, 255))
        else:
            off = draw(st.sampled_from(FLOAT_OFFSETS))
            b[off : off + 8] = struct.pack("<d", draw(F64))
    return bytes(b)


@st.composite
def payload(draw: st.DrawFn) -> bytes:
    base = draw(st.sampled_from(CORPUS))
    kind = draw(st.sampled_from(["bytes", "fields", "fields", "mutate", "both"]))
    if kind == "bytes":
        return draw(st.binary(max_size=140))
    if kind == "fields":
        return field_mutation(draw, base)
    if kind == "mutate":
        return mutate_bytes(draw, base, CORPUS)
    return mutate_bytes(draw, field_mutation(draw, base), CORPUS)


def check_decode(buf: bytes) -> None:
    try:
        st_ = wire.decode_state(buf)
    except wire.PayloadError as exc:
        assert isinstance(exc.reason, wire.PayloadReason)
        return
    n_plan = 0 if st_.plan_enu_m is None else st_.plan_enu_m.shape[0]
    assert len(buf) == wire.payload_size(buf[2], n_plan)
    assert 1 <= st_.vehicle_id <= wire.MAX_VEHICLE_ID
    assert all(math.isfinite(v) for v in (st_.t_s, *st_.pos_enu_m, *st_.vel_enu_m_s))
    if len(buf) == wire.PAYLOAD_V1_SIZE:
        assert wire.encode_state(st_) == buf[:3] + b"\x00" + buf[4:]  # flags are ignored
    else:  # v2/v3: unused flag bits are ignored, leg 0 not settled goes back as v1 (v2)
        back = wire.decode_state(wire.encode_state(st_))
        fields = ("vehicle_id", "seq", "t_s", "leg_index", "leg_settled")
        assert all(getattr(back, f) == getattr(st_, f) for f in fields)
        assert back.pos_enu_m.tobytes() == st_.pos_enu_m.tobytes()
        assert back.vel_enu_m_s.tobytes() == st_.vel_enu_m_s.tobytes()


def test_decoder_only_raises_payload_error() -> None:
    tally = Tally()

    @fuzz_settings(120)
    @given(st.lists(payload(), min_size=BATCH, max_size=BATCH))
    def one_round(batch: list[bytes]) -> None:
        for buf in batch:
            check_decode(buf)
        tally.add(len(batch))

    run_rounds(one_round)
    print(f"\ndecoder fuzz: {tally.n} payloads")
    if budget_s() == 0:
        assert tally.n >= MIN_CI_INPUTS


# Keys that match the bus's subscription (mavformation/<swarm>/vehicles/*/state) but whose id
# segment is not canonical or not in range: each must be a bad_key drop.
ODD_SEGMENTS = ["0", "007", "65536", "99999999999999999999", "-1", "+2", "2.0", "1e3", "abc",
                "\u0663", "２", "x" * 200, "%32", "2 ", " 2", "0x2", "_"]  # fmt: skip


@pytest.fixture(scope="module")
def injector() -> Iterator[tuple[ZenohNeighbourBus, Any]]:
    """Bus ``OWN`` listening on a free port and a raw zenoh peer session connected to it."""
    ep = f"tcp/127.0.0.1:{free_block(1)}"
    bus = ZenohNeighbourBus(OWN, SWARM, ZenohSessionConfig(listen=(ep,)), SimClock())
    try:
        raw = zenoh.open(build_zenoh_config("peer", [], [ep]))
    except Exception:
        bus.close()
        raise
    try:
        yield bus, raw
    finally:
        raw.close()
        bus.close()


def _put(raw: Any, key: str, data: bytes) -> bool:
    """Put ``data`` on ``key``; False if zenoh refuses the key expression (nothing sent)."""
    try:
        raw.put(key, data, congestion_control=zenoh.CongestionControl.BLOCK)
    except zenoh.ZError:
        return False
    return True


def _settle(bus: ZenohNeighbourBus, raw: Any, seq: int) -> bool:
    """A sentinel valid state from vehicle 9 after the fuzz (same session, so in order)."""
    import time

    _put(raw, wire.state_key(SWARM, 9), valid(9, seq))
    deadline = time.monotonic() + 10.0
    while time.monotonic() < deadline:
        st_ = bus.neighbours().get(9)
        if st_ is not None and st_.seq == seq:
            return True
        time.sleep(0.01)
    return False


def test_bus_accept_path_survives_fuzzed_puts(injector: Any) -> None:
    import time

    bus, raw = injector
    received = 0
    for seq in range(400):  # prime the route: until vehicle 9 is accepted
        _put(raw, wire.state_key(SWARM, 9), valid(9, seq))
        received += 1
        time.sleep(0.01)
        if 9 in bus.neighbours():
            break
    assert 9 in bus.neighbours(), "zenoh route never came up"
    # priming puts still in flight are counted before the final sentinel (same session, in order)
    tally = Tally()

    @fuzz_settings(60)
    @given(
        st.lists(
            st.tuples(
                st.one_of(
                    st.sampled_from([*SENDERS, OWN]).map(lambda v: wire.state_key(SWARM, v)),
                    st.sampled_from(ODD_SEGMENTS).map(
                        lambda s: f"{wire.KEY_ROOT}/{SWARM}/vehicles/{s}/state"
                    ),
                ),
                payload(),
            ),
            min_size=BATCH,
            max_size=BATCH,
        )
    )
    def one_round(batch: list[tuple[str, bytes]]) -> None:
        nonlocal received
        for key, data in batch:
            received += _put(raw, key, data)
        tally.add(len(batch))

    t0 = time.monotonic()
    run_rounds(one_round)
    # keys outside the subscription are never delivered: they must not be counted at all
    for key in (f"{wire.KEY_ROOT}/{SWARM}/vehicles/2/state/x", f"{wire.KEY_ROOT}/other/x"):
        _put(raw, key, valid())
    # and one of each bus-level drop for sure (the fuzz hits them only by chance)
    for key, data in (
        (wire.state_key(SWARM, OWN), valid(OWN)),
        (wire.state_key(SWARM, 2), valid(3)),
        (f"{wire.KEY_ROOT}/{SWARM}/vehicles/02/state", valid(2)),
    ):
        received += _put(raw, key, data)
    sentinel = 10**9
    assert _settle(bus, raw, sentinel), "the bus no longer accepts a valid state"
    received += 1
    elapsed = time.monotonic() - t0
    c = bus.counters()  # every put before the sentinel is counted: it was accepted after them
    total = sum(c[k] for k in COUNTER_NAMES)
    print(f"\nbus fuzz: {tally.n} puts in {elapsed:.1f} s; counters {c}")
    if budget_s() == 0:
        assert tally.n >= MIN_CI_INPUTS
    assert bus.neighbours()[9].seq == sentinel
    assert set(c) == set(COUNTER_NAMES), c  # no counter outside the documented names
    assert total == received, f"accepted + drops = {total}, received {received}"
    assert c["bad_key"] > 0 and c["own_id"] > 0 and c["key_mismatch"] > 0
