"""Bad input never crashes a vehicle: each kind is rejected, answered where the protocol allows
(COMMAND_ACK / STATUSTEXT / PARAM_VALUE echo), counted, and the vehicle keeps flying and
answering. One test per kind; a hovering (--in-air) vehicle, real UDP, pymavlink framing."""

from __future__ import annotations

import contextlib
import math
import socket
import struct
from collections.abc import Iterator
from typing import Any

import pytest
from pymavlink.dialects.v20 import common as mavlink

ATT_THRUST = 0b0000_0111


class _Buf:
    def __init__(self) -> None:
        self.data = b""

    def write(self, b: bytes) -> None:
        self.data = bytes(b)


def frame(msg: Any, sysid: int = 250, compid: int = 191) -> bytes:
    """Real MAVLink 2 bytes of ``msg`` packed by pymavlink."""
    buf = _Buf()
    mav = mavlink.MAVLink(buf, srcSystem=sysid, srcComponent=compid)
    mav.send(msg)
    return buf.data


@contextlib.contextmanager
def hovering(ports: Any, mh: Any) -> Iterator[tuple[Any, Any, socket.socket]]:
    """An in-air vehicle holding at 2 m, an API client, and a raw UDP socket to its API port."""
    cfg = mh.make_config(0, ports, in_air=True, start_world_ned_m=(0.0, 0.0, -2.0))
    raw = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    with mh.run_inprocess([cfg]) as vehicles, mh.client(ports.api_port_base) as c:
        try:
            c.wait_heartbeat()
            yield vehicles[0], c, raw
        finally:
            raw.close()


def wait_for(pred: Any, timeout: float = 2.0) -> bool:
    """Poll ``pred`` (vehicle state read across threads) until true or timeout."""
    import time

    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if pred():
            return True
        time.sleep(0.01)
    return bool(pred())


def send_raw(raw: socket.socket, ports: Any, data: bytes) -> None:
    raw.sendto(data, ("127.0.0.1", ports.api_local_base))


def still_answering(v: Any, c: Any, sysid: int = 1) -> None:
    """The vehicle answers a parameter read, keeps its heartbeat and keeps holding 2 m."""
    pv = c.get_param(sysid, "COM_OF_LOSS_T")
    assert pv is not None and pv.param_value == pytest.approx(1.0)
    hb = c.recv("HEARTBEAT", 2.0)
    assert hb is not None and hb.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED
    lp = c.recv("LOCAL_POSITION_NED", 1.0)
    assert lp is not None and abs(lp.z + 2.0) < 0.3


def expect_statustext(c: Any, word: str) -> None:
    """Wait for a STATUSTEXT containing ``word`` (chunks of long texts are joined)."""
    seen = ""
    for _ in range(50):
        m = c.recv("STATUSTEXT", 2.0)
        assert m is not None, f"no STATUSTEXT containing {word!r}; got {seen!r}"
        seen += m.text if m.chunk_seq else "|" + m.text
        if word in seen:
            return


def _hb() -> Any:
    return mavlink.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3)


def test_truncated_frame(ports: Any, mh: Any) -> None:
    with hovering(ports, mh) as (v, c, raw):
        send_raw(raw, ports, frame(_hb())[:7])
        send_raw(raw, ports, frame(_hb()))  # a good frame right after is still parsed
        expect_statustext(c, "truncated")
        assert v.counters.counts["truncated_frame"] == 1
        still_answering(v, c)


def test_corrupted_frame_bad_crc(ports: Any, mh: Any) -> None:
    with hovering(ports, mh) as (v, c, raw):
        data = bytearray(
            frame(mavlink.MAVLink_param_request_read_message(1, 1, b"COM_OF_LOSS_T", -1))
        )
        data[12] ^= 0x55  # flip payload bits: CRC no longer matches
        send_raw(raw, ports, bytes(data))
        expect_statustext(c, "bad_crc")
        assert v.counters.counts["bad_crc"] == 1
        still_answering(v, c)


def test_garbage_bytes(ports: Any, mh: Any) -> None:
    with hovering(ports, mh) as (v, c, raw):
        send_raw(raw, ports, b"hello, not mavlink" + frame(_hb()))
        expect_statustext(c, "bad_prefix")
        assert v.counters.counts["bad_prefix"] >= 1
        still_answering(v, c)


def test_unknown_message_id(ports: Any, mh: Any) -> None:
    with hovering(ports, mh) as (v, c, raw):
        payload = b"\x01\x02\x03\x04"
        msgid = 60123
        hdr = struct.pack(
            "<BBBBBBBHB", 0xFD, len(payload), 0, 0, 0, 250, 191, msgid & 0xFFFF, msgid >> 16
        )
        send_raw(raw, ports, hdr + payload + b"\x00\x00")
        expect_statustext(c, "unknown_msgid")
        assert v.counters.counts["unknown_msgid"] == 1
        still_answering(v, c)


def test_command_for_another_system_is_ignored(ports: Any, mh: Any) -> None:
    with hovering(ports, mh) as (v, c, raw):
        c.mav.command_long_send(
            7, 1, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, 0, 21196, 0, 0, 0, 0, 0
        )
        assert c.recv("COMMAND_ACK", 0.5) is None  # not ours to answer: MAVLink says ignore
        c.mav.set_attitude_target_send(0, 7, 1, ATT_THRUST, [1, 0, 0, 0], 0, 0, 0, 0.0)
        assert wait_for(lambda: v.counters.counts.get("wrong_target") == 2)
        assert v.autopilot.armed and v.autopilot.last_setpoint is None
        still_answering(v, c)


SETPOINT_CASES = {
    "nan_q": (dict(q=[math.nan, 0, 0, 0]), "setpoint_nonfinite", "NaN"),
    "inf_thrust": (dict(thrust=math.inf), "setpoint_nonfinite", "NaN"),
    "nan_in_rate": (dict(rates=(math.nan, 0.0, 0.0)), "setpoint_nonfinite", "NaN"),
    "quat_norm": (dict(q=[1.0015, 0, 0, 0]), "setpoint_quat_norm", "not unit"),
    "thrust_high": (dict(thrust=1.2), "setpoint_thrust_range", "thrust"),
    "thrust_negative": (dict(thrust=-0.1), "setpoint_thrust_range", "thrust"),
    "throttle_ignored": (dict(mask=ATT_THRUST | 64), "setpoint_throttle_ignored", "throttle"),
    "attitude_ignored_no_rates": (
        dict(mask=0b1000_0111),
        "setpoint_type_mask_contradictory",
        "rates",
    ),
    "unknown_mask_bit": (dict(mask=ATT_THRUST | 8), "setpoint_type_mask_unsupported", "type_mask"),
}


@pytest.mark.parametrize("case", list(SETPOINT_CASES))
def test_bad_setpoint(case: str, ports: Any, mh: Any) -> None:
    fields, kind, word = SETPOINT_CASES[case]
    with hovering(ports, mh) as (v, c, raw):
        q = fields.get("q", [1.0, 0.0, 0.0, 0.0])
        rates = fields.get("rates", (0.0, 0.0, 0.0))
        thrust = fields.get("thrust", 0.0)  # 0 thrust would drop it: must not be applied
        for _ in range(3):
            c.mav.set_attitude_target_send(
                0, 1, 1, fields.get("mask", ATT_THRUST), q, *rates, thrust
            )
        expect_statustext(c, word)
        assert wait_for(lambda: v.counters.counts.get(kind) == 3)
        assert v.autopilot.last_setpoint is None  # nothing accepted
        ack = c.set_mode_px4(1, 6)  # and no stream counts as running
        assert ack is not None and ack.result == mavlink.MAV_RESULT_DENIED
        still_answering(v, c)


def test_command_with_infinite_or_nan_parameter(ports: Any, mh: Any) -> None:
    with hovering(ports, mh) as (v, c, raw):
        ack = c.command(1, mavlink.MAV_CMD_USER_1, 1.0, math.inf, 0.0)
        assert ack is not None and ack.result == mavlink.MAV_RESULT_DENIED
        ack = c.command(1, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, math.nan)
        assert ack is not None and ack.result == mavlink.MAV_RESULT_DENIED
        assert v.counters.counts["command_nonfinite"] == 1
        assert v.counters.counts["command_refused"] == 1
        assert v.table.get("SIM_DIST_FY") == 0.0
        still_answering(v, c)


def test_unsupported_command(ports: Any, mh: Any) -> None:
    with hovering(ports, mh) as (v, c, raw):
        ack = c.command(1, mavlink.MAV_CMD_PREFLIGHT_CALIBRATION, 1.0)
        assert ack is not None and ack.result == mavlink.MAV_RESULT_UNSUPPORTED
        still_answering(v, c)


@pytest.mark.parametrize(
    ("name", "value", "word"),
    [
        ("COM_OF_LOSS_T", math.nan, "not finite"),
        ("COM_OF_LOSS_T", 1e9, "outside"),
        ("MAV_SYS_ID", 3.0, "read-only"),
        ("NO_SUCH_PARAM", 1.0, "no parameter"),
    ],
)
def test_bad_param_set(name: str, value: float, word: str, ports: Any, mh: Any) -> None:
    with hovering(ports, mh) as (v, c, raw):
        c.mav.param_set_send(1, 1, name.encode(), value, mavlink.MAV_PARAM_TYPE_REAL32)
        expect_statustext(c, word)
        if name in v.table:  # refused: the current value is echoed back (after the text)
            pv = c.recv("PARAM_VALUE", 2.0, param_id=name)
            assert pv is not None
            got = pv.param_value
            if pv.param_type == mavlink.MAV_PARAM_TYPE_INT32:  # PX4 bytewise encoding
                got = struct.unpack("<i", struct.pack("<f", got))[0]
            assert got == v.table.get(name) != value
        assert (
            v.counters.counts.get("param_set_rejected", 0)
            + v.counters.counts.get("param_unknown", 0)
            == 1
        )
        still_answering(v, c)
