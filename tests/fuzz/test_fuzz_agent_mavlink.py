"""Target 2: the agent's MAVLink input. A ``MavlinkVehicleLink`` connected to a real hovering
``sim-vehicles`` (subprocess, 127.0.0.1) gets thousands of generated and mutated datagrams on its
port, some claiming the vehicle's identity; afterwards its receive thread is alive, no input
raised in it (``handler_error``/``parse_error``), the drops are counted, and ``latest_state()``
yields fresh states at the vehicle's true position again within a bound.

Valid frames claiming the vehicle's identity are spoofing (only signing, item 4, can refuse
them): they are fuzzed too, and the link must recover from them (states at the true position
again within 4 s: 1 s of out-of-order states after a spoofed future time_boot_ms, 2 s of
a spoofed origin until the vehicle's own GPS_GLOBAL_ORIGIN comes again).
"""

from __future__ import annotations

import math
import time
from collections.abc import Iterator
from typing import Any

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from pymavlink.dialects.v20 import common as mavlink

from mavformation.adapters.mavlink.link import MavlinkLinkConfig, MavlinkVehicleLink
from mavlink_common.geo import GeoPoint

from . import (
    F32,
    MIN_CI_INPUTS,
    Tally,
    budget_s,
    fuzz_settings,
    int_bounds,
    mutate_bytes,
    overwrite_payload,
    pack,
    raw_header_frame,
    recrc,
    run_rounds,
)
from .conftest import free_block, sim_vehicles, udp_sender

pytestmark = pytest.mark.integration

WORLD = GeoPoint(47.397742, 8.545594, 488.0)
START_NED = (3.0, 4.0, -2.0)
START_ENU = np.array([4.0, 3.0, 2.0])
VEH, COMP = 1, 1
BATCH = 25
EXAMPLES = 80  # 80 x 25 = 2000 datagrams per CI round


def corpus() -> list[bytes]:
    m = mavlink
    vehicle = [
        m.MAVLink_heartbeat_message(m.MAV_TYPE_QUADROTOR, m.MAV_AUTOPILOT_PX4, 0x81, 0, 4, 3),
        m.MAVLink_local_position_ned_message(0, 1.0, 2.0, -3.0, 0.0, 0.0, 0.0),
        m.MAVLink_attitude_quaternion_message(0, 1, 0, 0, 0, 0, 0, 0, [0, 0, 0, 0]),
        m.MAVLink_command_ack_message(m.MAV_CMD_SET_MESSAGE_INTERVAL, 0, 0, 0, 245, 191),
        m.MAVLink_param_value_message(b"MPC_THR_HOVER", 0.5, m.MAV_PARAM_TYPE_REAL32, 1, 0),
        m.MAVLink_statustext_message(4, b"fuzz", 0, 0),
        m.MAVLink_timesync_message(1, 2),
        m.MAVLink_gps_global_origin_message(473977420, 85455940, 488000, 0),
    ]
    out = [pack(msg, VEH, COMP, seq=i) for i, msg in enumerate(vehicle)]
    out += [pack(msg, 77, 1) for msg in vehicle[:3]]  # another system
    out += [pack(vehicle[0], VEH, 190), pack(vehicle[1], VEH, COMP, v1=True)]
    return out


CORPUS = corpus()


def field_level(draw: st.DrawFn) -> bytes:
    """A valid LOCAL_POSITION_NED / HEARTBEAT / ATTITUDE_QUATERNION with boundary fields."""
    m = mavlink
    u8 = st.sampled_from(int_bounds(8, False))
    t = st.sampled_from([*int_bounds(32, False), 1000, 10**6])
    kind = draw(st.integers(0, 2))
    if kind == 0:
        msg = m.MAVLink_local_position_ned_message(draw(t), *[draw(F32) for _ in range(6)])
    elif kind == 1:
        msg = m.MAVLink_heartbeat_message(draw(u8), draw(u8), draw(u8), draw(t), draw(u8),
                                          draw(u8))  # fmt: skip
    else:
        msg = m.MAVLink_attitude_quaternion_message(
            draw(t), *[draw(F32) for _ in range(7)], [draw(F32) for _ in range(4)]
        )
    sysid = draw(st.sampled_from([VEH, VEH, 0, 77, 255]))
    return pack(msg, sysid, draw(st.sampled_from([COMP, COMP, 0, 190])), draw(u8))


@st.composite
def datagram(draw: st.DrawFn) -> bytes:
    kind = draw(st.sampled_from(["random", "header", "mutate", "mutate", "recrc", "recrc",
                                 "fields", "multi"]))  # fmt: skip
    if kind == "random":
        out = draw(st.binary(max_size=300))
    elif kind == "header":
        out = raw_header_frame(draw)
    elif kind == "mutate":
        out = mutate_bytes(draw, draw(st.sampled_from(CORPUS)), CORPUS)
    elif kind == "recrc":
        out = recrc(overwrite_payload(draw, draw(st.sampled_from(CORPUS))))
    elif kind == "fields":
        out = field_level(draw)
    else:
        frames = draw(st.lists(st.sampled_from(CORPUS), min_size=2, max_size=5))
        i = draw(st.integers(0, len(frames) - 1))
        frames[i] = mutate_bytes(draw, frames[i], CORPUS)
        out = b"".join(frames)
    return out


@pytest.fixture(scope="module")
def linked() -> Iterator[MavlinkVehicleLink]:
    base = free_block(4)
    args = ["--count", "1", "--api-port-base", str(base), "--api-local-base", str(base + 1),
            "--gcs-port", str(base + 2), "--gcs-local-base", str(base + 3), "--in-air",
            "--start-positions", ",".join(map(str, START_NED))]  # fmt: skip
    with sim_vehicles(*args):
        cfg = MavlinkLinkConfig(mass_kg=1.0, world_ref=WORLD, listen_port=base, vehicle_sysid=VEH)
        link = MavlinkVehicleLink(cfg)
        try:
            link.connect(timeout_s=15.0)
            yield link
        finally:
            link.close()


def fresh_true_state(link: MavlinkVehicleLink, timeout_s: float = 4.0) -> Any:
    """The first state, within ``timeout_s``, that is at the vehicle's true position."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        own = link.wait_state(0.5)
        if own is not None and np.allclose(own.pos_enu_m, START_ENU, atol=0.03):
            return own
    return None


def _round(s: Any, port: int, link: MavlinkVehicleLink, tally: Tally) -> Any:
    @fuzz_settings(EXAMPLES)
    @given(st.lists(datagram(), min_size=BATCH, max_size=BATCH))
    def one_round(batch: list[bytes]) -> None:
        for d in batch:
            if d:
                s.sendto(d[:65000], ("127.0.0.1", port))
        tally.add(len(batch))
        time.sleep(0.002)
        assert link._thread.is_alive(), "the link's receive thread died"

    return one_round


def test_link_survives_fuzzed_datagrams(linked: MavlinkVehicleLink) -> None:
    link = linked
    first = fresh_true_state(link)
    assert first is not None
    before = link.counters()
    tally = Tally()
    t0 = time.monotonic()
    with udp_sender() as s:
        run_rounds(_round(s, link.cfg.listen_port, link, tally))
        # The random draws reach a well-framed non-finite state from the vehicle's own id only
        # now and then: one of each kind of non-finite field, so that its counter is checked.
        mav = mavlink.MAVLink(None, srcSystem=VEH, srcComponent=COMP)
        for bad in (math.nan, math.inf, -math.inf):
            msg = mav.local_position_ned_encode(0, bad, 0.0, 0.0, 0.0, 0.0, 0.0)
            s.sendto(msg.pack(mav), ("127.0.0.1", link.cfg.listen_port))
    elapsed = time.monotonic() - t0
    own = fresh_true_state(link)
    after = link.counters()
    grew = {k: after[k] - before.get(k, 0) for k in after if after[k] != before.get(k, 0)}
    print(f"\nagent link fuzz: {tally.n} datagrams in {elapsed:.1f} s, counters grew: {grew}")
    if budget_s() == 0:
        assert tally.n >= MIN_CI_INPUTS
    assert link._thread.is_alive()
    assert own is not None, "no fresh state at the true position after the fuzz"
    assert own.t_s > first.t_s and math.isfinite(own.t_s)
    assert link.vehicle_alive()
    for kind in ("bad_crc", "bad_prefix", "truncated_frame", "unknown_msgid", "other_sysid",
                 "nonfinite_state"):  # fmt: skip
        assert grew.get(kind, 0) > 0, (kind, grew)
    assert "parse_error" not in grew, grew
    assert "handler_error" not in grew, grew


def test_spoofed_origin_heals_within_the_origin_stream(linked: MavlinkVehicleLink) -> None:
    """Without signing, a valid GPS_GLOBAL_ORIGIN claiming the vehicle's sysid moves the world
    ENU offset (MAVLink cannot tell it from the vehicle's); the vehicle's own origin stream
    (0.5 Hz) puts it back: the wrong offset lasts at most one stream period (2 s) + margin."""
    link = linked
    assert fresh_true_state(link) is not None
    g = link._view.gps_origin
    assert g is not None
    lat, lon, alt = round(g.lat_deg * 1e7), round(g.lon_deg * 1e7), round(g.alt_m * 1e3)
    spoof = mavlink.MAVLink_gps_global_origin_message(lat + 10000, lon, alt, 0)  # +111 m N
    before = link.counters().get("origin_changed", 0)
    with udp_sender() as s:
        s.sendto(pack(spoof, VEH, COMP), ("127.0.0.1", link.cfg.listen_port))
    t0 = time.monotonic()
    deadline = t0 + 1.0
    while link.counters().get("origin_changed", 0) == before and time.monotonic() < deadline:
        time.sleep(0.005)
    assert link.counters().get("origin_changed", 0) > before, "the spoof was not even seen"
    own = fresh_true_state(link, 3.0)
    healed = time.monotonic() - t0
    print(f"\nspoofed origin: states wrong for {healed * 1e3:.0f} ms")
    assert own is not None and healed < 2.5
