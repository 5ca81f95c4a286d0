"""Fuzzing of the four input paths (issue 5, item 3): the vehicle's MAVLink input, the agent's
MAVLink input, the Zenoh state payload (decoder and bus accept path) and the scenario loader.

Each target feeds thousands of generated and mutated inputs (bit flips, truncation, splicing,
field boundary values, NaN/inf floats, frames with a recomputed CRC so that garbage reaches the
message handlers) and then checks that the process still answers correctly.

Budget: ``MAVFORMATION_FUZZ_SECONDS`` (per target; unset = one CI round, >= 1000 inputs each);
``tools/fuzz.py --minutes N`` sets it. Shared generators live here (test modules import them);
fixtures are in conftest.py.
"""

from __future__ import annotations

import math
import os
import struct
import time
from collections.abc import Callable
from typing import Any

os.environ.setdefault("MAVLINK20", "1")

import tomli_w  # noqa: E402
from hypothesis import HealthCheck, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402
from pymavlink.dialects.v20 import common as mavlink  # noqa: E402

# --------------------------------------------------------------------------- budget

BUDGET_ENV = "MAVFORMATION_FUZZ_SECONDS"
MIN_CI_INPUTS = 1000


def budget_s() -> float:
    """Seconds each target keeps fuzzing (0: a single CI round)."""
    try:
        return max(0.0, float(os.environ.get(BUDGET_ENV, "0")))
    except ValueError:
        return 0.0


def fuzz_settings(max_examples: int) -> settings:
    """Hypothesis settings of one round (a long run repeats rounds, with new random inputs)."""
    return settings(
        max_examples=max_examples,
        deadline=None,
        suppress_health_check=list(HealthCheck),
        database=None,
        print_blob=True,
    )


def run_rounds(one_round: Callable[[], None]) -> int:
    """Run ``one_round`` (a hypothesis test) once, or again and again until the budget is
    spent (each round draws new random inputs); returns the number of rounds."""
    deadline = time.monotonic() + budget_s()
    rounds = 0
    while True:
        one_round()
        rounds += 1
        if time.monotonic() >= deadline:
            return rounds


class Tally:
    """Inputs fed to a target (printed by each test and checked against MIN_CI_INPUTS)."""

    def __init__(self) -> None:
        self.n = 0

    def add(self, k: int = 1) -> None:
        self.n += k


# --------------------------------------------------------------------------- values

BOUNDARY_FLOATS = [
    0.0, -0.0, 1.0, -1.0, 0.5, 1.0000001, 1e-45, -1e-45, 1.17549435e-38, 3.4028235e38,
    -3.4028235e38, math.nan, -math.nan, math.inf, -math.inf, 2.0, 1e9, -1e9,
]  # fmt: skip
F32 = st.one_of(
    st.sampled_from(BOUNDARY_FLOATS),
    st.floats(width=32, allow_nan=True, allow_infinity=True),
)
F64 = st.one_of(
    st.sampled_from([*BOUNDARY_FLOATS, 1e39, 1.7976931348623157e308, 5e-324]),
    st.floats(allow_nan=True, allow_infinity=True),
)


def int_bounds(bits: int, signed: bool) -> list[int]:
    lo, hi = (-(1 << (bits - 1)), (1 << (bits - 1)) - 1) if signed else (0, (1 << bits) - 1)
    return sorted({lo, lo + 1, -1 if signed else 1, 0, 1, hi - 1, hi})


# --------------------------------------------------------------------------- MAVLink frames


class _Buf:
    def __init__(self) -> None:
        self.data = b""

    def write(self, b: bytes) -> None:
        self.data = bytes(b)


def pack(msg: Any, sysid: int = 250, compid: int = 191, seq: int = 0, v1: bool = False) -> bytes:
    """Real MAVLink bytes of ``msg`` (MAVLink 2 unless ``v1``)."""
    mav = mavlink.MAVLink(_Buf(), srcSystem=sysid, srcComponent=compid)
    mav.seq = seq % 256
    if v1:
        mav.WIRE_PROTOCOL_VERSION = "1.0"
        return bytes(msg.pack(mav, force_mavlink1=True))
    return bytes(msg.pack(mav))


def recrc(frame: bytes) -> bytes:
    """``frame`` (MAVLink 1 or 2, any payload bytes) with the CRC its message id expects, so a
    mutated payload passes the parser and reaches the handlers. Unknown ids: unchanged."""
    if len(frame) < 8:
        return frame
    if frame[0] == 0xFD:
        if len(frame) < 12:
            return frame
        n, msgid, hdr = frame[1], frame[7] | frame[8] << 8 | frame[9] << 16, 10
    elif frame[0] == 0xFE:
        n, msgid, hdr = frame[1], frame[5], 6
    else:
        return frame
    cls = mavlink.mavlink_map.get(msgid)
    end = hdr + n
    if cls is None or len(frame) < end + 2:
        return frame
    crc = mavlink.x25crc(frame[1:end])
    crc.accumulate(struct.pack("B", cls.crc_extra))
    return frame[:end] + struct.pack("<H", crc.crc) + frame[end + 2 :]


def mutate_bytes(draw: st.DrawFn, data: bytes, corpus: list[bytes]) -> bytes:
    """One structural mutation of ``data``: bit flips, a boundary byte, truncation, extension,
    splicing with another corpus entry, duplication, byte deletion/insertion."""
    b = bytearray(data)
    op = draw(st.sampled_from(["flip", "flip", "byte", "trunc", "extend", "splice", "dup",
                               "delete", "insert", "zero_len"]))  # fmt: skip
    if op == "flip" and b:
        for _ in range(draw(st.integers(1, 4))):
            i = draw(st.integers(0, len(b) - 1))
            b[i] ^= 1 << draw(st.integers(0, 7))
    elif op == "byte" and b:
        i = draw(st.integers(0, len(b) - 1))
        b[i] = draw(st.sampled_from([0x00, 0x01, 0x7F, 0x80, 0xFD, 0xFE, 0xFF]))
    elif op == "trunc":
        b = b[: draw(st.integers(0, max(0, len(b) - 1)))]
    elif op == "extend":
        b += draw(st.binary(min_size=1, max_size=300))
    elif op == "splice":
        other = draw(st.sampled_from(corpus))
        b = b[: draw(st.integers(0, len(b)))] + other[draw(st.integers(0, len(other))) :]
    elif op == "dup":
        b = b * draw(st.integers(2, 4))
    elif op == "delete" and b:
        i = draw(st.integers(0, len(b) - 1))
        del b[i : i + draw(st.integers(1, 8))]
    elif op == "insert":
        i = draw(st.integers(0, len(b)))
        b[i:i] = draw(st.binary(min_size=1, max_size=8))
    elif op == "zero_len" and len(b) > 1:
        b[1] = draw(st.sampled_from([0, 1, 255]))
    return bytes(b)


def overwrite_payload(draw: st.DrawFn, frame: bytes) -> bytes:
    """Random bytes over part of a MAVLink 2 payload (length kept): reaches the handler once
    ``recrc`` fixes the CRC. Floats become NaN/inf/boundaries now and then."""
    if len(frame) < 12 or frame[0] != 0xFD:
        return frame
    n = frame[1]
    b = bytearray(frame)
    for _ in range(draw(st.integers(1, 3))):
        if n == 0:
            break
        i = draw(st.integers(0, n - 1))
        if draw(st.booleans()) and i + 4 <= n:
            b[10 + i : 14 + i] = struct.pack("<f", draw(F32))
        else:
            chunk = draw(st.binary(min_size=1, max_size=min(8, n - i)))
            b[10 + i : 10 + i + len(chunk)] = chunk
    return bytes(b)


def raw_header_frame(draw: st.DrawFn) -> bytes:
    """A MAVLink 2 header with arbitrary length, flags, ids and message id, random payload."""
    n = draw(st.integers(0, 255))
    payload = draw(st.binary(min_size=0, max_size=n + 4))
    hdr = struct.pack(
        "<BBBBBBBHB",
        0xFD,
        n,
        draw(st.sampled_from([0, 1, 2, 0x80, 0xFF])),
        draw(st.sampled_from([0, 1, 0xFF])),
        draw(st.integers(0, 255)),
        draw(st.sampled_from([0, 1, 7, 250, 255])),
        draw(st.sampled_from([0, 1, 191, 255])),
        draw(st.integers(0, 0xFFFF)),
        draw(st.sampled_from([0, 1, 0xFF])),
    )
    tail = draw(st.binary(min_size=0, max_size=2 + 13))
    return hdr + payload + tail


def to_toml(doc: dict[str, Any]) -> str:
    """A TOML document of ``doc`` (values: what tomllib returns, plus nan/inf floats)."""
    return tomli_w.dumps(doc)
