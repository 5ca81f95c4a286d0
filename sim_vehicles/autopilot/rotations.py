"""Small rotation helpers for the autopilot side: quaternions (w, x, y, z), NED -> FRD.

Pure: standard library only (kept scalar for speed at 50 Hz x many vehicles).
"""

from __future__ import annotations

import math

Quat = tuple[float, float, float, float]
Vec3 = tuple[float, float, float]


def quat_norm(q: Quat) -> float:
    """Euclidean norm of a quaternion."""
    return math.sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3])


def quat_normalized(q: Quat) -> Quat:
    """Unit quaternion with w >= 0 (same rotation)."""
    n = quat_norm(q)
    s = 1.0 / n if q[0] >= 0.0 else -1.0 / n
    return (q[0] * s, q[1] * s, q[2] * s, q[3] * s)


def quat_to_euler_rad(q_ned_frd: Quat) -> Vec3:
    """(roll, pitch, yaw) [rad], ZYX convention, of the rotation NED -> FRD."""
    w, x, y, z = q_ned_frd
    roll = math.atan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y))
    pitch = math.asin(max(-1.0, min(1.0, 2.0 * (w * y - z * x))))
    yaw = math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
    return roll, pitch, yaw


def euler_to_quat(roll_rad: float, pitch_rad: float, yaw_rad: float) -> Quat:
    """Quaternion (w, x, y, z) of ZYX Euler angles [rad]."""
    cr, sr = math.cos(roll_rad / 2), math.sin(roll_rad / 2)
    cp, sp = math.cos(pitch_rad / 2), math.sin(pitch_rad / 2)
    cy, sy = math.cos(yaw_rad / 2), math.sin(yaw_rad / 2)
    return (
        cr * cp * cy + sr * sp * sy,
        sr * cp * cy - cr * sp * sy,
        cr * sp * cy + sr * cp * sy,
        cr * cp * sy - sr * sp * cy,
    )


def quat_from_body_z_and_yaw(z_frd_in_ned: Vec3, yaw_rad: float) -> Quat:
    """Attitude whose body z axis (FRD, down) is the unit vector ``z_frd_in_ned`` with heading
    ``yaw_rad``, as PX4's ``bodyzToAttitude``: body x lies in the plane of the heading."""
    zx, zy, zz = z_frd_in_ned
    yc = (-math.sin(yaw_rad), math.cos(yaw_rad), 0.0)
    # x_b = yc x z_b
    xx = yc[1] * zz - yc[2] * zy
    xy = yc[2] * zx - yc[0] * zz
    xz = yc[0] * zy - yc[1] * zx
    n = math.sqrt(xx * xx + xy * xy + xz * xz)
    if n < 1e-9:  # thrust horizontal and along the heading: degenerate, pick any x
        xx, xy, xz, n = 1.0, 0.0, 0.0, 1.0
    xx, xy, xz = xx / n, xy / n, xz / n
    # y_b = z_b x x_b
    yx = zy * xz - zz * xy
    yy = zz * xx - zx * xz
    yz = zx * xy - zy * xx
    return _quat_from_matrix(((xx, yx, zx), (xy, yy, zy), (xz, yz, zz)))


def _quat_from_matrix(r: tuple[Vec3, Vec3, Vec3]) -> Quat:
    """Quaternion of a rotation matrix whose columns are the body axes in NED."""
    tr = r[0][0] + r[1][1] + r[2][2]
    if tr > 0.0:
        s = 2.0 * math.sqrt(tr + 1.0)
        q = (0.25 * s, (r[2][1] - r[1][2]) / s, (r[0][2] - r[2][0]) / s, (r[1][0] - r[0][1]) / s)
    elif r[0][0] > r[1][1] and r[0][0] > r[2][2]:
        s = 2.0 * math.sqrt(1.0 + r[0][0] - r[1][1] - r[2][2])
        q = ((r[2][1] - r[1][2]) / s, 0.25 * s, (r[0][1] + r[1][0]) / s, (r[0][2] + r[2][0]) / s)
    elif r[1][1] > r[2][2]:
        s = 2.0 * math.sqrt(1.0 + r[1][1] - r[0][0] - r[2][2])
        q = ((r[0][2] - r[2][0]) / s, (r[0][1] + r[1][0]) / s, 0.25 * s, (r[1][2] + r[2][1]) / s)
    else:
        s = 2.0 * math.sqrt(1.0 + r[2][2] - r[0][0] - r[1][1])
        q = ((r[1][0] - r[0][1]) / s, (r[0][2] + r[2][0]) / s, (r[1][2] + r[2][1]) / s, 0.25 * s)
    return quat_normalized(q)


def body_z_in_ned(q_ned_frd: Quat) -> Vec3:
    """Body z axis (FRD down) expressed in NED: third column of R(q)."""
    w, x, y, z = q_ned_frd
    return (2.0 * (x * z + w * y), 2.0 * (y * z - w * x), 1.0 - 2.0 * (x * x + y * y))
