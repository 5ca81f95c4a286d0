"""Frame conventions: world ENU / NED, body FLU / FRD, quaternions (w, x, y, z).

A quaternion ``q_A_B`` (written ``q_a_b`` in names) rotates body-frame vectors into frame A:
v_A = R(q_A_B) v_B. MAVLink's attitude quaternions are ``q_ned_frd``; the controller's are
``q_enu_flu`` (as MAVROS converts them).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
from numpy.typing import ArrayLike, NDArray

F64 = NDArray[np.float64]

# Vector maps: ENU <-> NED swaps x/y and negates z; FLU <-> FRD negates y and z.
_T_NED_ENU: F64 = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])
_T_FLU_FRD: F64 = np.diag([1.0, -1.0, -1.0])
_S = math.sqrt(0.5)
_Q_NED_ENU: F64 = np.array([0.0, _S, _S, 0.0])  # pi about (x+y)/sqrt(2): the rotation _T_NED_ENU
_Q_FLU_FRD: F64 = np.array([0.0, 1.0, 0.0, 0.0])  # pi about x: the rotation _T_FLU_FRD


def enu_to_ned(v_enu: ArrayLike) -> F64:
    """(East, North, Up) -> (North, East, Down)."""
    v = np.asarray(v_enu, dtype=np.float64)
    return np.array([v[1], v[0], -v[2]])


def ned_to_enu(v_ned: ArrayLike) -> F64:
    """(North, East, Down) -> (East, North, Up); the map is its own inverse."""
    return enu_to_ned(v_ned)


def quat_mul(p: ArrayLike, q: ArrayLike) -> F64:
    """Hamilton product p * q, both (w, x, y, z)."""
    pw, px, py, pz = np.asarray(p, dtype=np.float64).tolist()  # floats: cheaper than np scalars
    qw, qx, qy, qz = np.asarray(q, dtype=np.float64).tolist()
    return np.array(
        [
            pw * qw - px * qx - py * qy - pz * qz,
            pw * qx + px * qw + py * qz - pz * qy,
            pw * qy - px * qz + py * qw + pz * qx,
            pw * qz + px * qy - py * qx + pz * qw,
        ]
    )


def quat_to_dcm(q: ArrayLike) -> F64:
    """Rotation matrix R(q) with v_A = R v_B for q = q_A_B (w, x, y, z), normalised first."""
    w, x, y, z = np.asarray(q, dtype=np.float64) / np.linalg.norm(q)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )


def dcm_to_quat(R: ArrayLike) -> F64:
    """Quaternion (w, x, y, z), w >= 0, of a rotation matrix (Shepperd's method)."""
    rows = np.asarray(R, dtype=np.float64).reshape(9).tolist()
    return np.array(dcm_to_quat_floats(rows))


def dcm_to_quat_floats(m: Sequence[float]) -> tuple[float, float, float, float]:
    """:func:`dcm_to_quat` of a row-major 3x3 given as 9 floats (the per-step path)."""
    m00, m01, m02, m10, m11, m12, m20, m21, m22 = m
    tr = m00 + m11 + m22
    if tr > 0.0:
        s = 2.0 * math.sqrt(tr + 1.0)
        q = (0.25 * s, (m21 - m12) / s, (m02 - m20) / s, (m10 - m01) / s)
    elif m00 > m11 and m00 > m22:
        s = 2.0 * math.sqrt(1.0 + m00 - m11 - m22)
        q = ((m21 - m12) / s, 0.25 * s, (m01 + m10) / s, (m02 + m20) / s)
    elif m11 > m22:
        s = 2.0 * math.sqrt(1.0 + m11 - m00 - m22)
        q = ((m02 - m20) / s, (m01 + m10) / s, 0.25 * s, (m12 + m21) / s)
    else:
        s = 2.0 * math.sqrt(1.0 + m22 - m00 - m11)
        q = ((m10 - m01) / s, (m02 + m20) / s, (m12 + m21) / s, 0.25 * s)
    w, x, y, z = q
    n = math.sqrt(w * w + x * x + y * y + z * z)
    if w < 0.0:
        n = -n
    return (w / n, x / n, y / n, z / n)


def _canonical(q: F64) -> F64:
    q = q / math.sqrt(q.dot(q))  # np.linalg.norm's own formula, without its Python overhead
    return -q if q[0] < 0 else q


def q_ned_frd_from_q_enu_flu(q_enu_flu: ArrayLike) -> F64:
    """R_ned_frd = T_ned_enu R_enu_flu T_flu_frd, as a quaternion with w >= 0."""
    return _canonical(quat_mul(quat_mul(_Q_NED_ENU, q_enu_flu), _Q_FLU_FRD))


def q_enu_flu_from_q_ned_frd(q_ned_frd: ArrayLike) -> F64:
    """Inverse of :func:`q_ned_frd_from_q_enu_flu` (both fixed rotations are involutions)."""
    return _canonical(quat_mul(quat_mul(_Q_NED_ENU, q_ned_frd), _Q_FLU_FRD))


def normalized_thrust(thrust_n: float, max_thrust_n: float) -> float:
    """Collective thrust (N) -> MAVLink's normalized 0..1 (linear, PX4 semantics), clipped."""
    if not max_thrust_n > 0:
        raise ValueError(f"max_thrust_n: must be > 0, got {max_thrust_n}")
    return min(1.0, max(0.0, thrust_n / max_thrust_n))


def max_thrust_from_hover(mass_kg: float, g_m_s2: float, hover_thrust_norm: float) -> float:
    """Thrust scale learnt from an autopilot's hover-thrust parameter (PX4 MPC_THR_HOVER)."""
    if not 0.0 < hover_thrust_norm < 1.0:
        raise ValueError(f"hover_thrust_norm: must be in (0, 1), got {hover_thrust_norm}")
    return mass_kg * g_m_s2 / hover_thrust_norm
