"""What goes on the wire between agents: the Zenoh key space and the state payloads v1-v3.

Pure: standard library ``struct``/``math``/``re`` and numpy only (no zenoh). See docs/zenoh.md.

Payload v1, little-endian, fixed size ``PAYLOAD_V1_SIZE`` = 66 bytes:

====== ==== ====== ====================================================
offset size type   field
====== ==== ====== ====================================================
0      2    bytes  magic ``b"MF"``
2      1    u8     version = 1
3      1    u8     flags (reserved: sent as 0, ignored on receipt)
4      2    u16    sender vehicle id (1..65535; 0 is reserved)
6      4    u32    seq (rises by one per published state)
10     8    f64    t_s: swarm-clock time of the measurement [s]
18     24   3xf64  pos_enu_m: x East, y North, z Up [m]
42     24   3xf64  vel_enu_m_s [m/s]
====== ==== ====== ====================================================

Payload v2 (``PAYLOAD_V2_SIZE`` = 69 bytes): v1's fields with version = 2, then the sender's
formation leg (core/leg_reference.py):

====== ==== ====== ====================================================
66     2    u16    leg index (0-based)
68     1    u8     leg flags: bit 0 = settled in that leg; other bits sent as 0, ignored
====== ==== ====== ====================================================

A state in leg 0 and not settled is sent as v1 (which reads as exactly that), so a swarm without
legs sends v1 only and agents of either build fly together; both versions are read.

Payload v3 (``PAYLOAD_V3_HEAD_SIZE`` + 12 P bytes, P in 1..``MAX_PLAN_POINTS``): v2's fields
with version = 3, then the sender's shared plan (``neighbour_prediction = "shared_plan"``,
core/separation.py): its predicted positions at t_s + j dt, j = 1..P, as offsets from pos_enu_m
in float32 (6 um at 100 m):

====== ===== ====== ====================================================
69     1     u8     P, the number of plan points
70     4     f32    dt: plan_dt_s, the points' spacing [s] (> 0)
74     12 P  Px3f32 offsets (point - pos_enu_m), ENU [m]
====== ===== ====== ====================================================

A state without a plan is sent as v1 or v2 as before; every version is read.
"""

from __future__ import annotations

import math
import re
import struct
from enum import StrEnum

import numpy as np
from numpy.typing import NDArray

from mavformation.agent.ports import NeighbourState

MAGIC = b"MF"
VERSION_V1 = 1
VERSION_V2 = 2
VERSION = 3  # the newest this build reads and writes
_V1 = struct.Struct("<2sBBHId3d3d")
_V2 = struct.Struct("<2sBBHId3d3dHB")
_V3_HEAD = struct.Struct("<2sBBHId3d3dHBBf")
PAYLOAD_V1_SIZE = _V1.size  # 66
PAYLOAD_V2_SIZE = _V2.size  # 69
PAYLOAD_V3_HEAD_SIZE = _V3_HEAD.size  # 74
MAX_PLAN_POINTS = 32
_MAX_OFFSET_M = 1.0e4  # a plan reaches this far from the state at most (float32: 1 mm there)
_SIZES = {VERSION_V1: PAYLOAD_V1_SIZE, VERSION_V2: PAYLOAD_V2_SIZE}
MAX_LEG_INDEX = 0xFFFF
_SETTLED = 0x01
_HEADER_SIZE = 4  # magic + version + flags: enough to tell what the rest should be
MAX_VEHICLE_ID = 0xFFFF
MAX_SEQ = 0xFFFF_FFFF

KEY_ROOT = "mavformation"
_SWARM_RE = re.compile(r"[A-Za-z0-9_-]+")


class PayloadReason(StrEnum):
    """Why a received payload was rejected (also the bus's drop-counter names)."""

    SHORT = "short"
    LONG = "long"
    MAGIC = "magic"
    VERSION = "version"
    NON_FINITE = "non_finite"
    BAD_ID = "bad_id"
    PLAN = "plan"  # v3: a plan point count or spacing out of range


class PayloadError(ValueError):
    """A payload that is not a valid v1-v3 state; ``reason`` says which check failed."""

    def __init__(self, reason: PayloadReason, detail: str) -> None:
        super().__init__(f"bad state payload ({reason.value}): {detail}")
        self.reason = reason


def _check_vec3(name: str, v: np.ndarray) -> tuple[float, float, float]:
    arr = np.asarray(v, dtype=np.float64)
    if arr.shape != (3,):
        raise ValueError(f"{name} must have shape (3,), got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} must be finite, got {arr.tolist()}")
    return float(arr[0]), float(arr[1]), float(arr[2])


def encode_state(state: NeighbourState) -> bytes:
    """Encode a state as payload v1 (leg 0, not settled) or v2; ValueError if it cannot be
    represented faithfully."""
    if not 1 <= state.vehicle_id <= MAX_VEHICLE_ID:
        raise ValueError(f"vehicle_id must be in 1..{MAX_VEHICLE_ID}, got {state.vehicle_id}")
    if not 0 <= state.seq <= MAX_SEQ:
        raise ValueError(f"seq must be in 0..{MAX_SEQ}, got {state.seq}")
    if not math.isfinite(state.t_s):
        raise ValueError(f"t_s must be finite, got {state.t_s}")
    pos = _check_vec3("pos_enu_m", state.pos_enu_m)
    vel = _check_vec3("vel_enu_m_s", state.vel_enu_m_s)
    head = (state.vehicle_id, state.seq, float(state.t_s), *pos, *vel)
    if state.leg_index == 0 and not state.leg_settled and state.plan_enu_m is None:
        return _V1.pack(MAGIC, VERSION_V1, 0, *head)
    if not 0 <= state.leg_index <= MAX_LEG_INDEX:
        raise ValueError(f"leg_index must be in 0..{MAX_LEG_INDEX}, got {state.leg_index}")
    flags = _SETTLED if state.leg_settled else 0
    if state.plan_enu_m is None:
        return _V2.pack(MAGIC, VERSION_V2, 0, *head, state.leg_index, flags)
    plan = np.asarray(state.plan_enu_m, dtype=np.float64)
    if plan.ndim != 2 or plan.shape[1] != 3 or not 1 <= plan.shape[0] <= MAX_PLAN_POINTS:
        raise ValueError(
            f"plan_enu_m must be (P, 3) with P in 1..{MAX_PLAN_POINTS}, got {plan.shape}"
        )
    offsets = plan - np.array(pos)
    if not (np.all(np.isfinite(offsets)) and np.abs(offsets).max() < _MAX_OFFSET_M):
        raise ValueError(
            f"plan_enu_m: offsets from pos_enu_m must be finite and < {_MAX_OFFSET_M:g} m"
        )
    if not (math.isfinite(state.plan_dt_s) and state.plan_dt_s > 0):
        raise ValueError(f"plan_dt_s must be finite and > 0, got {state.plan_dt_s}")
    out = _V3_HEAD.pack(
        MAGIC, VERSION, 0, *head, state.leg_index, flags, plan.shape[0], state.plan_dt_s
    )
    tail: bytes = offsets.astype("<f4").tobytes()
    return out + tail


def _frozen_vec3(values: tuple[float, ...]) -> np.ndarray:
    arr = np.array(values, dtype=np.float64)
    arr.flags.writeable = False  # shared between threads by the bus: keep it immutable
    return arr


def decode_state(buf: bytes) -> NeighbourState:
    """Decode payload v1, v2 or v3; PayloadError(reason) for anything that is not a valid state.

    The returned arrays are read-only.
    """
    n = len(buf)
    if n < _HEADER_SIZE:
        raise PayloadError(PayloadReason.SHORT, f"{n} bytes, header needs {_HEADER_SIZE}")
    if buf[0:2] != MAGIC:
        raise PayloadError(PayloadReason.MAGIC, f"starts with {bytes(buf[0:2])!r}, not {MAGIC!r}")
    version = buf[2]
    if version == VERSION:
        return _decode_v3(buf)
    size = _SIZES.get(version)
    if size is None:
        raise PayloadError(
            PayloadReason.VERSION, f"version {version}, this build reads {VERSION_V1}..{VERSION}"
        )
    if n < size:
        raise PayloadError(PayloadReason.SHORT, f"{n} bytes, v{version} is {size}")
    if n > size:
        raise PayloadError(PayloadReason.LONG, f"{n} bytes, v{version} is {size}")
    leg_index, leg_flags = 0, 0
    if version == VERSION_V1:
        _, _, _flags, sender, seq, t_s, px, py, pz, vx, vy, vz = _V1.unpack(buf)
    else:
        _, _, _flags, sender, seq, t_s, px, py, pz, vx, vy, vz, leg_index, leg_flags = _V2.unpack(
            buf
        )
    if sender == 0:
        raise PayloadError(PayloadReason.BAD_ID, "sender id 0 is reserved")
    floats = (t_s, px, py, pz, vx, vy, vz)
    if not all(map(math.isfinite, floats)):
        raise PayloadError(PayloadReason.NON_FINITE, f"t, pos, vel = {floats}")
    return _state(sender, seq, t_s, (px, py, pz), (vx, vy, vz), leg_index, leg_flags)


BAD_KEY = "bad_key"  # key is not mavformation/<swarm>/vehicles/<id>/state
KEY_MISMATCH = "key_mismatch"  # payload sender differs from the id in the key (spoofing)


def decode_keyed(key: str, payload: bytes, swarm: str) -> NeighbourState | tuple[str, str]:
    """The state a sample on ``key`` carries, or (drop reason, detail): the bus's checks of key,
    payload and sender, in its order (an agent host's fan-out decodes once for its buses)."""
    key_id = vehicle_id_from_key(key, swarm, "state")
    if key_id is None:
        return BAD_KEY, f"unexpected key {key!r}"
    try:
        state = decode_state(payload)
    except PayloadError as exc:
        return exc.reason.value, f"on {key}: {exc}"
    if state.vehicle_id != key_id:
        return KEY_MISMATCH, f"payload from {state.vehicle_id} published on {key}"
    return state


def payload_size(version: int, plan_points: int = 0) -> int:
    """A valid payload's size in bytes (v3: with ``plan_points`` points)."""
    if version == VERSION:
        return PAYLOAD_V3_HEAD_SIZE + 12 * plan_points
    return _SIZES[version]


def _decode_v3(buf: bytes) -> NeighbourState:
    n = len(buf)
    if n < PAYLOAD_V3_HEAD_SIZE:
        raise PayloadError(
            PayloadReason.SHORT, f"{n} bytes, v3 needs {PAYLOAD_V3_HEAD_SIZE} + 12 P"
        )
    (_, _, _flags, sender, seq, t_s, px, py, pz, vx, vy, vz, leg_index, leg_flags, count,
     dt) = _V3_HEAD.unpack_from(buf)  # fmt: skip
    if not 1 <= count <= MAX_PLAN_POINTS:
        raise PayloadError(PayloadReason.PLAN, f"{count} plan points, must be 1..{MAX_PLAN_POINTS}")
    size = PAYLOAD_V3_HEAD_SIZE + 12 * count
    if n != size:
        reason = PayloadReason.SHORT if n < size else PayloadReason.LONG
        raise PayloadError(reason, f"{n} bytes, v3 with {count} plan points is {size}")
    if sender == 0:
        raise PayloadError(PayloadReason.BAD_ID, "sender id 0 is reserved")
    floats = (t_s, px, py, pz, vx, vy, vz, dt)
    if not all(map(math.isfinite, floats)):
        raise PayloadError(PayloadReason.NON_FINITE, f"t, pos, vel, dt = {floats}")
    if not dt > 0:
        raise PayloadError(PayloadReason.PLAN, f"plan dt {dt} s, must be > 0")
    offsets = np.frombuffer(buf, dtype="<f4", count=3 * count, offset=PAYLOAD_V3_HEAD_SIZE)
    if not np.all(np.isfinite(offsets)):
        raise PayloadError(PayloadReason.NON_FINITE, "plan offsets")
    if np.abs(offsets).max() >= _MAX_OFFSET_M:
        raise PayloadError(PayloadReason.PLAN, f"plan offsets of {_MAX_OFFSET_M:g} m or more")
    plan = np.array([px, py, pz]) + offsets.astype(np.float64).reshape(count, 3)
    plan.flags.writeable = False
    return _state(sender, seq, t_s, (px, py, pz), (vx, vy, vz), leg_index, leg_flags, plan, dt)


# --- key space -------------------------------------------------------------------------------


def validate_swarm(swarm: str) -> str:
    """Return ``swarm`` if it is a valid swarm name ([A-Za-z0-9_-]+), else ValueError."""
    if not isinstance(swarm, str) or _SWARM_RE.fullmatch(swarm) is None:
        raise ValueError(f"swarm name must match [A-Za-z0-9_-]+, got {swarm!r}")
    return swarm


def _vehicle_key(swarm: str, vehicle_id: int, leaf: str) -> str:
    validate_swarm(swarm)
    if not 1 <= vehicle_id <= MAX_VEHICLE_ID:
        raise ValueError(f"vehicle id must be in 1..{MAX_VEHICLE_ID}, got {vehicle_id}")
    return f"{KEY_ROOT}/{swarm}/vehicles/{vehicle_id}/{leaf}"


def state_key(swarm: str, vehicle_id: int) -> str:
    """``mavformation/<swarm>/vehicles/<id>/state``: where vehicle ``id`` publishes its state."""
    return _vehicle_key(swarm, vehicle_id, "state")


def alive_key(swarm: str, vehicle_id: int) -> str:
    """``mavformation/<swarm>/vehicles/<id>/alive``: vehicle ``id``'s liveliness token."""
    return _vehicle_key(swarm, vehicle_id, "alive")


def clock_key(swarm: str, vehicle_id: int) -> str:
    """``mavformation/<swarm>/vehicles/<id>/clock``: vehicle ``id``'s vote on the mission start
    (mavformation/agent/mission_clock.py)."""
    return _vehicle_key(swarm, vehicle_id, "clock")


def clock_wildcard(swarm: str) -> str:
    """Key expression matching every vehicle's clock vote in the swarm."""
    return f"{KEY_ROOT}/{validate_swarm(swarm)}/vehicles/*/clock"


def world_key(swarm: str, vehicle_id: int) -> str:
    """``mavformation/<swarm>/vehicles/<id>/world``: vehicle ``id``'s vote on the derived world
    (mavformation/agent/mission_world.py)."""
    return _vehicle_key(swarm, vehicle_id, "world")


def world_wildcard(swarm: str) -> str:
    """Key expression matching every vehicle's world vote in the swarm."""
    return f"{KEY_ROOT}/{validate_swarm(swarm)}/vehicles/*/world"


def state_wildcard(swarm: str) -> str:
    """Key expression matching every vehicle's state in the swarm."""
    return f"{KEY_ROOT}/{validate_swarm(swarm)}/vehicles/*/state"


def alive_wildcard(swarm: str) -> str:
    """Key expression matching every vehicle's liveliness token in the swarm."""
    return f"{KEY_ROOT}/{validate_swarm(swarm)}/vehicles/*/alive"


def vehicle_id_from_key(key: str, swarm: str, leaf: str) -> int | None:
    """The id in ``mavformation/<swarm>/vehicles/<id>/<leaf>``, or None if the key is not that.

    The id must be written canonically (decimal, no sign, no leading zero) and be in range.
    """
    parts = key.split("/")
    if len(parts) != 5 or parts[0] != KEY_ROOT or parts[1] != swarm:
        return None
    if parts[2] != "vehicles" or parts[4] != leaf:
        return None
    seg = parts[3]
    if not seg.isascii() or not seg.isdigit() or str(int(seg)) != seg:
        return None
    vid = int(seg)
    return vid if 1 <= vid <= MAX_VEHICLE_ID else None


def _state(
    sender: int,
    seq: int,
    t_s: float,
    pos: tuple[float, float, float],
    vel: tuple[float, float, float],
    leg_index: int,
    leg_flags: int,
    plan: NDArray[np.float64] | None = None,
    plan_dt_s: float = 0.0,
) -> NeighbourState:
    """The decoded state of every payload version (its fields already checked)."""
    return NeighbourState(
        vehicle_id=sender,
        t_s=t_s,
        pos_enu_m=_frozen_vec3(pos),
        vel_enu_m_s=_frozen_vec3(vel),
        seq=seq,
        leg_index=leg_index,
        leg_settled=bool(leg_flags & _SETTLED),
        plan_enu_m=plan,
        plan_dt_s=float(plan_dt_s),
    )
