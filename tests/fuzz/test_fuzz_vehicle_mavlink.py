"""Target 1: the vehicle's MAVLink input. A hovering vehicle (in-process Runner thread, real UDP
on 127.0.0.1) gets thousands of generated and mutated datagrams on its API and GCS ports; then
it still answers PARAM_REQUEST_READ on both links, still sends HEARTBEAT, holds its position
within 3 cm, its bad-input counters grew, and no input reached ``parse_error`` or
``handler_error`` (an exception inside the parser or a handler).

State-changing messages that are *valid* (CRC right) are aimed at another system (sysid 7):
without signing a valid command is obeyed by design, so it could legitimately move the vehicle.
"""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Iterator
from typing import Any

import pytest
from hypothesis import given
from hypothesis import strategies as st
from pymavlink.dialects.v20 import common as mavlink

from mavlink_common.geo import GeoPoint
from sim_vehicles.runner import Runner
from sim_vehicles.vehicle import SimVehicle
from sim_vehicles.vehicle_config import VehicleConfig
from tests.support.procs import wait_until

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
from .conftest import free_block, mini_client, udp_sender

pytestmark = pytest.mark.integration

US, OTHER = 1, 7
HOVER_Z = -2.0
BATCH = 25  # datagrams per hypothesis example
EXAMPLES = 60  # per link: 2 links x 60 x 25 = 3000 datagrams per CI round
# Valid frames of these types must not be for us (they may change the vehicle's state).
STATEFUL = {
    "COMMAND_LONG", "COMMAND_INT", "SET_MODE", "PARAM_SET", "MISSION_COUNT",
    "MISSION_CLEAR_ALL", "MISSION_ITEM_INT", "MISSION_ITEM", "PARAM_REQUEST_LIST",
}  # fmt: skip
READ_ONLY_COMMANDS = (
    mavlink.MAV_CMD_REQUEST_MESSAGE,
    mavlink.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES,
    mavlink.MAV_CMD_REQUEST_PROTOCOL_VERSION,
)


def corpus() -> list[bytes]:
    """Valid frames of every message the vehicle handles (stateful ones for sysid 7)."""
    m = mavlink
    msgs = [
        m.MAVLink_heartbeat_message(m.MAV_TYPE_GCS, m.MAV_AUTOPILOT_INVALID, 0, 0, 4, 3),
        m.MAVLink_param_request_read_message(US, 1, b"COM_OF_LOSS_T", -1),
        m.MAVLink_param_request_read_message(US, 1, b"", 3),
        m.MAVLink_param_request_list_message(OTHER, 1),
        m.MAVLink_param_set_message(OTHER, 1, b"SIM_DIST_FX", 5.0, m.MAV_PARAM_TYPE_REAL32),
        m.MAVLink_set_attitude_target_message(0, US, 1, 7, [1, 0, 0, 0], 0, 0, 0, math.nan),
        m.MAVLink_set_attitude_target_message(0, OTHER, 1, 7, [1, 0, 0, 0], 0, 0, 0, 0.6),
        m.MAVLink_command_long_message(
            OTHER, 1, m.MAV_CMD_COMPONENT_ARM_DISARM, 0, 0, 21196, 0, 0, 0, 0, 0
        ),  # fmt: skip
        m.MAVLink_command_long_message(US, 1, m.MAV_CMD_REQUEST_MESSAGE, 0, 30, 0, 0, 0, 0, 0, 0),
        m.MAVLink_command_int_message(
            OTHER, 1, 0, m.MAV_CMD_DO_REPOSITION, 0, 0, -1, 0, 0, 0, 473977420, 85455940, 500.0
        ),  # fmt: skip
        m.MAVLink_set_mode_message(OTHER, 1, 0),
        m.MAVLink_timesync_message(0, 123456789),
        m.MAVLink_mission_request_list_message(US, 1, 0),
        m.MAVLink_mission_count_message(OTHER, 1, 3, 0),
        m.MAVLink_mission_clear_all_message(OTHER, 1, 0),
        m.MAVLink_request_data_stream_message(US, 1, 0, 10, 1),
        m.MAVLink_local_position_ned_message(1, 0, 0, 0, 0, 0, 0),
    ]
    out = [pack(msg, seq=i) for i, msg in enumerate(msgs)]
    out += [pack(msgs[0], v1=True), pack(msgs[1], v1=True)]
    return out


CORPUS = corpus()
_checker = mavlink.MAVLink(None, 250, 191)
_checker.robust_parsing = True


def harmless(frame: bytes) -> bool:
    """False if ``frame`` parses as a valid stateful message addressed to us (or broadcast),
    or as a read-only command we do not expect (then it is not sent)."""
    try:
        msgs = _checker.parse_buffer(frame) or []
    except Exception:
        return True  # the vehicle must survive it: send it (a parse_error is a finding)
    finally:
        _checker.buf, _checker.buf_index = bytearray(), 0
        _checker.expected_length = mavlink.HEADER_LEN_V1 + 2
    for m in msgs:
        t = m.get_type()
        ours = getattr(m, "target_system", OTHER) in (0, US)
        if t in STATEFUL and ours:
            if t == "COMMAND_LONG" and m.command in READ_ONLY_COMMANDS:
                continue
            return False
        if t == "SET_ATTITUDE_TARGET" and ours and m.type_mask & 0x80 == 0:
            continue  # validated by the vehicle; the hovering vehicle ignores setpoints
    return True


def field_level(draw: st.DrawFn) -> bytes:
    """A valid frame with boundary / NaN / inf field values."""
    m = mavlink
    u8, u16, i32 = (st.sampled_from(int_bounds(b, s)) for b, s in ((8, 0), (16, 0), (32, 1)))
    kind = draw(st.integers(0, 5))
    if kind == 0:
        msg = m.MAVLink_set_attitude_target_message(
            draw(st.integers(0, 2**32 - 1)), draw(st.sampled_from([0, US, OTHER])), draw(u8),
            draw(u8), [draw(F32) for _ in range(4)], draw(F32), draw(F32), draw(F32), draw(F32),
        )  # fmt: skip
    elif kind == 1:
        cmd = draw(st.sampled_from([*READ_ONLY_COMMANDS, 0, 65535, 400, 176]))
        target = US if cmd in READ_ONLY_COMMANDS else OTHER
        msg = m.MAVLink_command_long_message(
            target, draw(u8), cmd, draw(u8), *[draw(F32) for _ in range(7)]
        )
    elif kind == 2:
        name = draw(st.binary(max_size=16))
        msg = m.MAVLink_param_request_read_message(
            draw(st.sampled_from([0, US])), draw(u8), name, draw(st.sampled_from(
                int_bounds(16, 1))),
        )  # fmt: skip
    elif kind == 3:
        msg = m.MAVLink_timesync_message(
            draw(st.sampled_from(int_bounds(64, 1))), draw(st.sampled_from(int_bounds(64, 1)))
        )
    elif kind == 4:
        msg = m.MAVLink_heartbeat_message(draw(u8), draw(u8), draw(u8), draw(i32) & 0xFFFFFFFF,
                                          draw(u8), draw(u8))  # fmt: skip
    else:
        msg = m.MAVLink_param_set_message(
            OTHER, draw(u8), draw(st.binary(max_size=16)), draw(F32), draw(u8)
        )
    return pack(msg, sysid=draw(u8), compid=draw(u8), seq=draw(u16))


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
    elif kind == "recrc":  # garbage fields with a correct CRC: reaches the handlers
        out = recrc(overwrite_payload(draw, draw(st.sampled_from(CORPUS))))
    elif kind == "fields":
        out = field_level(draw)
    else:  # several frames in one datagram, one of them mutated
        frames = draw(st.lists(st.sampled_from(CORPUS), min_size=2, max_size=5))
        i = draw(st.integers(0, len(frames) - 1))
        frames[i] = mutate_bytes(draw, frames[i], CORPUS)
        out = b"".join(frames)
    return out if harmless(out) else draw(st.sampled_from(CORPUS))


def _position(v: SimVehicle) -> tuple[float, float, float]:
    return v.kin.pos_ned_m


def _hovering(v: SimVehicle) -> bool:
    """Settled at the start height: within 5 cm of it and slower than 5 cm/s."""
    return abs(_position(v)[2] - HOVER_Z) < 0.05 and math.hypot(*v.kin.vel_ned_m_s) < 0.05


@pytest.fixture(scope="module")
def hovering() -> Iterator[tuple[SimVehicle, Any, threading.Thread]]:
    """One in-air vehicle holding 2 m, on a Runner thread; ports from a free block."""
    base = free_block(4)
    cfg = VehicleConfig(
        sysid=US,
        start_world_ned_m=(0.0, 0.0, HOVER_Z),
        world_ref=GeoPoint(47.397742, 8.545594, 488.0),
        api_local=("127.0.0.1", base),
        api_remote=("127.0.0.1", base + 1),
        gcs_local=("127.0.0.1", base + 2),
        gcs_remote=("127.0.0.1", base + 3),
        in_air=True,
    )
    v = SimVehicle(cfg, time.monotonic())
    runner = Runner([v], cfg.lockstep, cfg.step_s)
    thread = threading.Thread(target=runner.run, name="fuzz-sim-vehicles", daemon=True)
    thread.start()
    try:
        wait_until(lambda: _hovering(v), 10.0, "the vehicle hovering at its start")
        yield v, cfg, thread
    finally:
        runner.stop()
        thread.join(timeout=5.0)
        runner.close()
        assert not thread.is_alive(), "runner thread did not stop"


def _answers(v: SimVehicle, cfg: Any) -> None:
    """PARAM_VALUE on both links, HEARTBEAT, and the hover height."""
    for local, remote in ((cfg.api_local, cfg.api_remote), (cfg.gcs_local, cfg.gcs_remote)):
        with mini_client(remote[1]) as c:
            pv = c.get_param(US, "COM_OF_LOSS_T", local)
            assert pv is not None and pv.param_value == pytest.approx(1.0), local
            hb = c.recv("HEARTBEAT", 2.5)
            assert hb is not None and hb.get_srcSystem() == US, local
    assert abs(_position(v)[2] - HOVER_Z) < 0.1


def _round(s: Any, target: Any, thread: threading.Thread, tally: Tally) -> Any:
    @fuzz_settings(EXAMPLES)
    @given(st.lists(datagram(), min_size=BATCH, max_size=BATCH))
    def one_round(batch: list[bytes]) -> None:
        for d in batch:
            if d:
                s.sendto(d[:65000], target)
        tally.add(len(batch))
        time.sleep(0.002)  # let the vehicle thread drain (a loaded 2-core machine)
        assert thread.is_alive(), "the vehicle's runner thread died"

    return one_round


def test_vehicle_survives_fuzzed_datagrams(hovering: Any) -> None:
    v, cfg, thread = hovering
    _answers(v, cfg)
    before = dict(v.counters.counts)
    p0 = _position(v)
    tally = Tally()
    t0 = time.monotonic()
    with udp_sender() as s:
        for target in (cfg.api_local, cfg.gcs_local):
            run_rounds(_round(s, target, thread, tally))
    elapsed = time.monotonic() - t0
    assert thread.is_alive()
    _answers(v, cfg)  # its PARAM_VALUE answers requests sent after the fuzz: the fuzz is read
    p1 = _position(v)
    drift = math.dist(p0, p1)
    after = dict(v.counters.counts)
    grew = {k: after[k] - before.get(k, 0) for k in after if after[k] != before.get(k, 0)}
    print(f"\nvehicle fuzz: {tally.n} datagrams in {elapsed:.1f} s, drift {drift * 100:.2f} cm,"
          f" counters grew: {grew}")  # fmt: skip
    if budget_s() == 0:
        assert tally.n >= MIN_CI_INPUTS
    assert drift < 0.03, f"hover moved {drift:.3f} m"
    for kind in ("bad_crc", "bad_prefix", "truncated_frame", "unknown_msgid", "wrong_target"):
        assert grew.get(kind, 0) > 0, (kind, grew)
    assert "parse_error" not in grew, grew
    assert "handler_error" not in grew, grew
