"""Small float kernels shared by the inner loops: quaternions (w, x, y, z; ``qmul(a, b)`` is
a then b in body axes), rotation vectors, first-order low-pass factors, clamps.
Pure: imports only the standard library."""

from __future__ import annotations

import math
from collections.abc import Sequence

Quat = tuple[float, float, float, float]
Vec3 = tuple[float, float, float]


def qmul(a: Sequence[float], b: Sequence[float]) -> Quat:
    aw, ax, ay, az = a[0], a[1], a[2], a[3]
    bw, bx, by, bz = b[0], b[1], b[2], b[3]
    return (
        aw * bw - ax * bx - ay * by - az * bz,
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
    )


def qinv(q: Sequence[float]) -> Quat:
    return (q[0], -q[1], -q[2], -q[3])


def qnormalize(q: Sequence[float]) -> Quat:
    n = math.sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3])
    return (q[0] / n, q[1] / n, q[2] / n, q[3] / n)


def canonical(q: Quat) -> Quat:
    return (-q[0], -q[1], -q[2], -q[3]) if q[0] < 0.0 else q


def dcm_z(q: Sequence[float]) -> Vec3:
    """Body z axis in NED (third column of R(q))."""
    w, x, y, z = q[0], q[1], q[2], q[3]
    return (2.0 * (x * z + w * y), 2.0 * (y * z - w * x), 1.0 - 2.0 * (x * x + y * y))


def rotate(q: Sequence[float], v: Vec3) -> Vec3:
    """R(q) v."""
    p = qmul(qmul(q, (0.0, v[0], v[1], v[2])), qinv(q))
    return (p[1], p[2], p[3])


def rotation_vector(q: Quat) -> Vec3:
    """Axis * angle [rad] of the canonical unit quaternion ``q``."""
    w, x, y, z = canonical(q)
    s = math.sqrt(x * x + y * y + z * z)
    if s < 1e-12:
        return (2.0 * x, 2.0 * y, 2.0 * z)
    k = 2.0 * math.atan2(s, w) / s
    return (k * x, k * y, k * z)


def from_rotation_vector(v: Vec3) -> Quat:
    a = math.sqrt(v[0] * v[0] + v[1] * v[1] + v[2] * v[2])
    if a < 1e-12:
        return qnormalize((1.0, 0.5 * v[0], 0.5 * v[1], 0.5 * v[2]))
    s = math.sin(0.5 * a) / a
    return (math.cos(0.5 * a), s * v[0], s * v[1], s * v[2])


def lpf_alpha(cutoff_hz: float, h: float) -> float:
    return -math.expm1(-2.0 * math.pi * cutoff_hz * h)


def clamp(v: float, lo: float, hi: float) -> float:
    return lo if v < lo else (hi if v > hi else v)
