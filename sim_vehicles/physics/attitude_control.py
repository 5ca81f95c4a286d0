"""Inner loop of the simulated autopilot: attitude PD / body-rate P laws and the rotor mixer.

Frames: world NED, body FRD, quaternions (w, x, y, z) rotating FRD into NED. Torques in N m (FRD),
thrust in N along -z body, rotor speeds in rad/s (PX4 motor order, see dynamics.ROTOR_LAYOUT).
As in dynamics, the public numpy functions wrap plain-float kernels that Airframe calls directly.
Pure: imports only numpy and the standard library.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from sim_vehicles.physics.dynamics import RigidBodyState, allocation_matrix
from sim_vehicles.physics.params import VehicleParams

Quat = tuple[float, float, float, float]
Vec3 = tuple[float, float, float]

QUAT_NORM_TOLERANCE = 1e-3
"""Commanded quaternions must satisfy | |q| - 1 | <= this (ArduCopter's rule); renormalised."""


def _check_thrust(thrust_norm: float) -> float:
    t = float(thrust_norm)
    if not (math.isfinite(t) and 0.0 <= t <= 1.0):
        raise ValueError(f"thrust_norm: must be in [0, 1], got {thrust_norm!r}")
    return t


@dataclass(frozen=True)
class AttitudeThrustCmd:
    """Attitude setpoint ``q_ned_frd`` (w, x, y, z) and collective thrust ``thrust_norm`` in
    [0, 1] of ``max_thrust_n`` (linear: thrust_n = thrust_norm * max_thrust_n), as
    SET_ATTITUDE_TARGET. The quaternion is stored normalised."""

    q_ned_frd: Quat
    thrust_norm: float

    def __post_init__(self) -> None:
        q = self.q_ned_frd
        if len(q) != 4:
            raise ValueError(f"q_ned_frd: must have 4 elements (w, x, y, z), got {len(q)}")
        qf = [float(v) for v in q]
        n = math.sqrt(sum(v * v for v in qf))
        if not (math.isfinite(n) and abs(n - 1.0) <= QUAT_NORM_TOLERANCE):
            raise ValueError(
                f"q_ned_frd: must be a finite unit quaternion (| |q| - 1 | <= "
                f"{QUAT_NORM_TOLERANCE}), got {tuple(q)!r} with norm {n!r}"
            )
        object.__setattr__(self, "q_ned_frd", (qf[0] / n, qf[1] / n, qf[2] / n, qf[3] / n))
        object.__setattr__(self, "thrust_norm", _check_thrust(self.thrust_norm))


@dataclass(frozen=True)
class RatesThrustCmd:
    """Body-rate setpoint [rad/s, FRD] and collective thrust in [0, 1] of ``max_thrust_n``."""

    rates_frd_rad_s: Vec3
    thrust_norm: float

    def __post_init__(self) -> None:
        r = self.rates_frd_rad_s
        if len(r) != 3:
            raise ValueError(f"rates_frd_rad_s: must have 3 elements, got {len(r)}")
        rf = (float(r[0]), float(r[1]), float(r[2]))
        if not all(math.isfinite(v) for v in rf):
            raise ValueError(f"rates_frd_rad_s: must be finite, got {tuple(r)!r}")
        object.__setattr__(self, "rates_frd_rad_s", rf)
        object.__setattr__(self, "thrust_norm", _check_thrust(self.thrust_norm))


Command = AttitudeThrustCmd | RatesThrustCmd


@dataclass(frozen=True)
class ControlConsts:
    """Derived gains and mixer data for the float kernels (one instance per VehicleParams)."""

    ixx: float
    iyy: float
    izz: float
    kp_rp: float  # wn^2 [1/s^2]
    kd_rp: float  # 2 zeta wn [1/s]
    kp_y: float
    kd_y: float
    k_rate: float
    max_thrust_n: float
    w2_min: float
    w2_max: float
    # Columns of the inverse allocation: w^2 = inv_t T + inv_x tau_x + inv_y tau_y + inv_z tau_z
    inv_t: tuple[float, float, float, float]
    inv_x: tuple[float, float, float, float]
    inv_y: tuple[float, float, float, float]
    inv_z: tuple[float, float, float, float]


def _col(m: NDArray[np.float64], j: int) -> tuple[float, float, float, float]:
    return (float(m[0, j]), float(m[1, j]), float(m[2, j]), float(m[3, j]))


@functools.lru_cache(maxsize=64)
def control_consts(params: VehicleParams) -> ControlConsts:
    """Cached derived constants of ``params``."""
    inv: NDArray[np.float64] = np.linalg.inv(allocation_matrix(params)).astype(np.float64)
    wn, z = params.att_natural_freq_rad_s, params.att_damping
    wny, zy = params.yaw_natural_freq_rad_s, params.yaw_damping
    ixx, iyy, izz = (float(v) for v in params.inertia_kg_m2)
    return ControlConsts(
        ixx=ixx,
        iyy=iyy,
        izz=izz,
        kp_rp=wn * wn,
        kd_rp=2.0 * z * wn,
        kp_y=wny * wny,
        kd_y=2.0 * zy * wny,
        k_rate=params.rate_gain_1_s,
        max_thrust_n=params.max_thrust_n,
        w2_min=params.rotor_speed_min_rad_s**2,
        w2_max=params.rotor_speed_max_rad_s**2,
        inv_t=_col(inv, 0),
        inv_x=_col(inv, 1),
        inv_y=_col(inv, 2),
        inv_z=_col(inv, 3),
    )


def pd_torque_kernel(c: ControlConsts, s: Sequence[float], qd: Sequence[float]) -> Vec3:
    """PD torque [N m, FRD] towards ``qd`` for the 13-state ``s``.

    Error e = 2 sign(w_e) vec(q^* (x) q_d): the rotation from the current to the desired body
    frame in current body axes (~ angle error for small angles). torque = I (wn^2 e - 2 zeta wn
    omega) + omega x I omega, with roll/pitch gains on e_x, e_y and yaw gains on e_z.
    """
    qw, qx, qy, qz, wx, wy, wz = s[6], s[7], s[8], s[9], s[10], s[11], s[12]
    dw, dx, dy, dz = qd
    ew = qw * dw + qx * dx + qy * dy + qz * dz
    ex = qw * dx - dw * qx - (qy * dz - qz * dy)
    ey = qw * dy - dw * qy - (qz * dx - qx * dz)
    ez = qw * dz - dw * qz - (qx * dy - qy * dx)
    k = 2.0 if ew >= 0.0 else -2.0
    ixx, iyy, izz = c.ixx, c.iyy, c.izz
    return (
        ixx * (c.kp_rp * k * ex - c.kd_rp * wx) + (izz - iyy) * wy * wz,
        iyy * (c.kp_rp * k * ey - c.kd_rp * wy) + (ixx - izz) * wz * wx,
        izz * (c.kp_y * k * ez - c.kd_y * wz) + (iyy - ixx) * wx * wy,
    )


def rate_torque_kernel(c: ControlConsts, s: Sequence[float], rd: Sequence[float]) -> Vec3:
    """Rate-P torque [N m, FRD]: I k_rate (omega_d - omega) + omega x I omega."""
    wx, wy, wz = s[10], s[11], s[12]
    ixx, iyy, izz, k = c.ixx, c.iyy, c.izz, c.k_rate
    return (
        ixx * k * (rd[0] - wx) + (izz - iyy) * wy * wz,
        iyy * k * (rd[1] - wy) + (ixx - izz) * wz * wx,
        izz * k * (rd[2] - wz) + (iyy - ixx) * wx * wy,
    )


def mix_rotors(c: ControlConsts, thrust_n: float, tx: float, ty: float, tz: float) -> list[float]:
    """Rotor speed commands [rad/s] for thrust [N] and torque [N m, FRD], within [min, max].

    Saturation follows PX4's mixer with airmode off: roll/pitch first, but thrust may only be
    reduced (never raised) to make room for them; yaw last. With w^2 = C + k R + s Y (collective
    C = T / (4 kf) clamped to range, R the roll/pitch part, Y the yaw part; R and Y sum to zero
    over the rotors, so shifting C changes thrust only):
    1. the largest k in [0, 1] and C' <= C with every C' + k R_i in range;
    2. the largest s in [0, 1] with every C' + k R_i + s Y_i in range;
    3. a final clip against rounding.
    At idle thrust (C at minimum) roll/pitch authority is therefore zero, as on a real vehicle.
    """
    lo, hi = c.w2_min, c.w2_max
    ix, iy, iz = c.inv_x, c.inv_y, c.inv_z
    col = c.inv_t[0] * thrust_n  # inv_t has four equal entries 1 / (4 kf)
    col = lo if col < lo else (hi if col > hi else col)
    r0 = ix[0] * tx + iy[0] * ty
    r1 = ix[1] * tx + iy[1] * ty
    r2 = ix[2] * tx + iy[2] * ty
    r3 = ix[3] * tx + iy[3] * ty
    rmin, rmax = min(r0, r1, r2, r3), max(r0, r1, r2, r3)
    k = 1.0
    if rmax - rmin > hi - lo:
        k = (hi - lo) / (rmax - rmin)
    if rmin < 0.0 and col - lo < -k * rmin:
        k = (col - lo) / -rmin
    if col > hi - k * rmax:
        col = hi - k * rmax
    b0, b1, b2, b3 = col + k * r0, col + k * r1, col + k * r2, col + k * r3
    y0, y1, y2, y3 = iz[0] * tz, iz[1] * tz, iz[2] * tz, iz[3] * tz
    v0, v1, v2, v3 = b0 + y0, b1 + y1, b2 + y2, b3 + y3
    if lo <= min(v0, v1, v2, v3) and max(v0, v1, v2, v3) <= hi:  # usual case: nothing saturates
        return [math.sqrt(v0), math.sqrt(v1), math.sqrt(v2), math.sqrt(v3)]
    s = 1.0
    for bi, yi in ((b0, y0), (b1, y1), (b2, y2), (b3, y3)):
        v = bi + yi
        if yi > 0.0 and v > hi:
            s = min(s, max(0.0, (hi - bi) / yi))
        elif yi < 0.0 and v < lo:
            s = min(s, max(0.0, (lo - bi) / yi))
    out = []
    for bi, yi in ((b0, y0), (b1, y1), (b2, y2), (b3, y3)):
        v = bi + s * yi
        out.append(math.sqrt(lo if v < lo else (hi if v > hi else v)))
    return out


# ------------------------------------------------------------------ many vehicles at once
# The kernels above on arrays over vehicles (one params): the same operations in the same order,
# branches as selections, so each vehicle gets the same bits (tests/simulator).

F64 = NDArray[np.float64]


def pd_torque_kernel_many(
    c: ControlConsts, s: Sequence[F64], qd: Sequence[F64]
) -> tuple[F64, F64, F64]:
    """``pd_torque_kernel`` for arrays over vehicles."""
    qw, qx, qy, qz, wx, wy, wz = s[6], s[7], s[8], s[9], s[10], s[11], s[12]
    dw, dx, dy, dz = qd
    ew = qw * dw + qx * dx + qy * dy + qz * dz
    ex = qw * dx - dw * qx - (qy * dz - qz * dy)
    ey = qw * dy - dw * qy - (qz * dx - qx * dz)
    ez = qw * dz - dw * qz - (qx * dy - qy * dx)
    k = np.where(ew >= 0.0, 2.0, -2.0)
    ixx, iyy, izz = c.ixx, c.iyy, c.izz
    return (
        ixx * (c.kp_rp * k * ex - c.kd_rp * wx) + (izz - iyy) * wy * wz,
        iyy * (c.kp_rp * k * ey - c.kd_rp * wy) + (ixx - izz) * wz * wx,
        izz * (c.kp_y * k * ez - c.kd_y * wz) + (iyy - ixx) * wx * wy,
    )


def mix_rotors_many(c: ControlConsts, thrust_n: F64, tx: F64, ty: F64, tz: F64) -> list[F64]:
    """``mix_rotors`` for arrays over vehicles (see there for the saturation rules)."""
    lo, hi = c.w2_min, c.w2_max
    ix, iy, iz = c.inv_x, c.inv_y, c.inv_z
    col = c.inv_t[0] * thrust_n
    col = np.where(col < lo, lo, np.where(col > hi, hi, col))
    r = [ix[i] * tx + iy[i] * ty for i in range(4)]
    rmin = np.minimum(np.minimum(r[0], r[1]), np.minimum(r[2], r[3]))
    rmax = np.maximum(np.maximum(r[0], r[1]), np.maximum(r[2], r[3]))
    with np.errstate(divide="ignore", invalid="ignore"):  # quotients of unselected lanes
        k = np.where(rmax - rmin > hi - lo, (hi - lo) / (rmax - rmin), 1.0)
        k = np.where((rmin < 0.0) & (col - lo < -k * rmin), (col - lo) / -rmin, k)
    col = np.where(col > hi - k * rmax, hi - k * rmax, col)
    b = [col + k * r[i] for i in range(4)]
    y = [iz[i] * tz for i in range(4)]
    v = [b[i] + y[i] for i in range(4)]
    vmin = np.minimum(np.minimum(v[0], v[1]), np.minimum(v[2], v[3]))
    vmax = np.maximum(np.maximum(v[0], v[1]), np.maximum(v[2], v[3]))
    fits = (lo <= vmin) & (vmax <= hi)
    if fits.all():  # usual case: nothing saturates
        return [np.sqrt(v[i]) for i in range(4)]
    sc = np.ones_like(col)
    with np.errstate(divide="ignore", invalid="ignore"):
        for bi, yi, vi in zip(b, y, v, strict=True):
            sc = np.where(
                (yi > 0.0) & (vi > hi), np.minimum(sc, np.maximum(0.0, (hi - bi) / yi)), sc
            )
            sc = np.where(
                (yi < 0.0) & (vi < lo), np.minimum(sc, np.maximum(0.0, (lo - bi) / yi)), sc
            )
    out = []
    for bi, yi, vi in zip(b, y, v, strict=True):
        vs = bi + sc * yi
        vs = np.where(vs < lo, lo, np.where(vs > hi, hi, vs))
        with np.errstate(invalid="ignore"):  # sqrt of the unselected (saturated) lanes
            out.append(np.where(fits, np.sqrt(vi), np.sqrt(vs)))
    return out


def attitude_pd_torque(
    params: VehicleParams, state: RigidBodyState, q_des_ned_frd: ArrayLike
) -> NDArray[np.float64]:
    """PD torque [N m, FRD, shape (3,)] driving ``state`` to the attitude ``q_des_ned_frd``
    (w, x, y, z, normalised here); see ``pd_torque_kernel``."""
    qd = np.asarray(q_des_ned_frd, dtype=np.float64).reshape(4)
    qd = qd / np.linalg.norm(qd)
    s = [0.0] * 6 + [float(v) for v in state.q_ned_frd] + [float(v) for v in state.omega_frd_rad_s]
    return np.array(pd_torque_kernel(control_consts(params), s, [float(v) for v in qd]))


def rate_p_torque(
    params: VehicleParams, state: RigidBodyState, rates_des: ArrayLike
) -> NDArray[np.float64]:
    """Body-rate P torque [N m, FRD, shape (3,)] towards ``rates_des`` [rad/s, FRD]."""
    rd = [float(v) for v in np.asarray(rates_des, dtype=np.float64).reshape(3)]
    s = [0.0] * 10 + [float(v) for v in state.omega_frd_rad_s]
    return np.array(rate_torque_kernel(control_consts(params), s, rd))


def mix(params: VehicleParams, thrust_n: float, torque_frd_n_m: ArrayLike) -> NDArray[np.float64]:
    """Rotor speed commands [rad/s, shape (4,)] solving the allocation matrix for collective
    thrust [N] and body torque [N m, FRD], clipped to [rotor_speed_min, rotor_speed_max]."""
    tx, ty, tz = (float(v) for v in np.asarray(torque_frd_n_m, dtype=np.float64).reshape(3))
    return np.array(mix_rotors(control_consts(params), float(thrust_n), tx, ty, tz))
