"""6-DOF rigid-body dynamics of a quadrotor: rotor forces, Newton-Euler, RK4.

Frames: world NED (z down), body FRD; ``q_ned_frd`` is (w, x, y, z) with v_ned = R(q) v_frd.
The rigid-body state vector (13,) is ``[pos_ned_m(3), vel_ned_m_s(3), q_ned_frd(4),
omega_frd_rad_s(3)]``. Rotor speeds are inputs held constant over one integration step.

The public functions take and return numpy arrays; each is a thin wrapper over a plain-float
kernel (``_rk4``, ``_rotor_ft``) that ``Airframe`` calls directly, because numpy's per-call
overhead dominates for 3-vectors. There is one implementation of the physics.
Pure: imports only numpy and the standard library.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from sim_vehicles.params import Frame, VehicleParams

STATE_SIZE = 13
POS = slice(0, 3)
VEL = slice(3, 6)
QUAT = slice(6, 10)
OMEGA = slice(10, 13)

_S2 = math.sqrt(0.5)
# Rotor layouts, PX4 motor numbering: (x forward [arm lengths], y right [arm lengths], spin),
# spin +1 = counter-clockwise seen from above, whose reaction torque on the body is +z (FRD yaw).
ROTOR_LAYOUT: dict[Frame, tuple[tuple[float, float, float], ...]] = {
    # 1 front-right CCW, 2 rear-left CCW, 3 front-left CW, 4 rear-right CW
    "quad_x": ((_S2, _S2, 1.0), (-_S2, -_S2, 1.0), (_S2, -_S2, -1.0), (-_S2, _S2, -1.0)),
    # 1 right CCW, 2 left CCW, 3 front CW, 4 rear CW
    "quad_plus": ((0.0, 1.0, 1.0), (0.0, -1.0, 1.0), (1.0, 0.0, -1.0), (-1.0, 0.0, -1.0)),
}


@dataclass(frozen=True)
class RigidBodyState:
    """Snapshot of one vehicle. Arrays are float64 and should be treated as read-only."""

    pos_ned_m: NDArray[np.float64]
    """Position of the centre of mass, world NED [m], shape (3,)."""
    vel_ned_m_s: NDArray[np.float64]
    """Velocity, world NED [m/s], shape (3,)."""
    q_ned_frd: NDArray[np.float64]
    """Attitude (w, x, y, z), unit; rotates body FRD vectors into NED, shape (4,)."""
    omega_frd_rad_s: NDArray[np.float64]
    """Body angular rate, body FRD [rad/s], shape (3,)."""
    rotor_speed_rad_s: NDArray[np.float64]
    """Actual rotor speeds [rad/s], PX4 motor order, shape (4,)."""

    def to_vector(self) -> NDArray[np.float64]:
        """Rigid-body state vector (13,) (rotor speeds are not part of it)."""
        return np.concatenate(
            (self.pos_ned_m, self.vel_ned_m_s, self.q_ned_frd, self.omega_frd_rad_s)
        )

    @classmethod
    def from_vector(cls, x: ArrayLike, rotor_speed_rad_s: ArrayLike) -> RigidBodyState:
        """Build from a (13,) state vector and (4,) rotor speeds."""
        v = np.array(x, dtype=np.float64).reshape(STATE_SIZE)
        w = np.array(rotor_speed_rad_s, dtype=np.float64).reshape(4)
        return cls(v[POS].copy(), v[VEL].copy(), v[QUAT].copy(), v[OMEGA].copy(), w)


@dataclass(frozen=True)
class PlantConsts:
    """Derived constants used by the float kernels (one instance per VehicleParams)."""

    inv_m: float
    g: float
    ixx: float
    iyy: float
    izz: float
    drag_over_m: float
    kf: float
    kd: float
    # Allocation rows: w^2 -> (T, tau_x, tau_y, tau_z); each row has 4 coefficients.
    alloc: tuple[tuple[float, float, float, float], ...]


def allocation_matrix(params: VehicleParams) -> NDArray[np.float64]:
    """(4, 4) matrix A with [T, tau_x, tau_y, tau_z] = A @ w^2 (N, N m; body FRD; w in rad/s).

    Rotor i at (x_i, y_i) in FRD pushes -z with kf w_i^2: tau_x = -y_i f_i, tau_y = x_i f_i;
    its drag reaction is tau_z = spin_i kd w_i^2.
    """
    kf, kd, arm = params.thrust_factor_n_s2, params.torque_factor_n_m_s2, params.arm_length_m
    layout = ROTOR_LAYOUT[params.frame]
    a = np.empty((4, 4), dtype=np.float64)
    for i, (x, y, spin) in enumerate(layout):
        a[0, i] = kf
        a[1, i] = -y * arm * kf
        a[2, i] = x * arm * kf
        a[3, i] = spin * kd
    return a


@functools.lru_cache(maxsize=64)
def plant_consts(params: VehicleParams) -> PlantConsts:
    """Cached derived constants of ``params``."""
    a = allocation_matrix(params)
    alloc = tuple((float(r[0]), float(r[1]), float(r[2]), float(r[3])) for r in a)
    ixx, iyy, izz = (float(v) for v in params.inertia_kg_m2)
    return PlantConsts(
        inv_m=1.0 / params.mass_kg,
        g=params.g_m_s2,
        ixx=ixx,
        iyy=iyy,
        izz=izz,
        drag_over_m=params.linear_drag_n_s_m / params.mass_kg,
        kf=params.thrust_factor_n_s2,
        kd=params.torque_factor_n_m_s2,
        alloc=alloc,
    )


def _rotor_ft(c: PlantConsts, w: Sequence[float]) -> tuple[float, float, float, float]:
    """(T [N], tau_x, tau_y, tau_z [N m, FRD]) from rotor speeds w [rad/s]."""
    s0, s1, s2, s3 = w[0] * w[0], w[1] * w[1], w[2] * w[2], w[3] * w[3]
    r0, r1, r2, r3 = c.alloc
    return (
        r0[0] * s0 + r0[1] * s1 + r0[2] * s2 + r0[3] * s3,
        r1[0] * s0 + r1[1] * s1 + r1[2] * s2 + r1[3] * s3,
        r2[0] * s0 + r2[1] * s1 + r2[2] * s2 + r2[3] * s3,
        r3[0] * s0 + r3[1] * s1 + r3[2] * s2 + r3[3] * s3,
    )


def _deriv(
    c: PlantConsts,
    s: Sequence[float],
    u: tuple[float, float, float, float, float, float, float],
) -> list[float]:
    """Time derivative of the 13-state ``s``; ``u`` = (T/m, tau_x, tau_y, tau_z, ax_d, ay_d,
    az_d + g) with the disturbance already divided by m (accelerations in NED)."""
    _, _, _, vx, vy, vz, qw, qx, qy, qz, wx, wy, wz = s
    a_t, tx, ty, tz, adx, ady, adz = u
    dm = c.drag_over_m
    # Thrust acts along -z_body; third column of R(q) is z_body in NED.
    ax = -a_t * 2.0 * (qx * qz + qw * qy) + adx - dm * vx
    ay = -a_t * 2.0 * (qy * qz - qw * qx) + ady - dm * vy
    az = -a_t * (1.0 - 2.0 * (qx * qx + qy * qy)) + adz - dm * vz
    # q_dot = 1/2 q (x) (0, omega_frd)
    dqw = -0.5 * (qx * wx + qy * wy + qz * wz)
    dqx = 0.5 * (qw * wx + qy * wz - qz * wy)
    dqy = 0.5 * (qw * wy + qz * wx - qx * wz)
    dqz = 0.5 * (qw * wz + qx * wy - qy * wx)
    # Euler: I omega_dot = tau - omega x (I omega)
    ixx, iyy, izz = c.ixx, c.iyy, c.izz
    dwx = (tx - (izz - iyy) * wy * wz) / ixx
    dwy = (ty - (ixx - izz) * wz * wx) / iyy
    dwz = (tz - (iyy - ixx) * wx * wy) / izz
    return [vx, vy, vz, ax, ay, az, dqw, dqx, dqy, dqz, dwx, dwy, dwz]


def _inputs(
    c: PlantConsts, ft: tuple[float, float, float, float], fd: Sequence[float]
) -> tuple[float, float, float, float, float, float, float]:
    im = c.inv_m
    return (ft[0] * im, ft[1], ft[2], ft[3], fd[0] * im, fd[1] * im, fd[2] * im + c.g)


def _rk4(
    c: PlantConsts,
    s: list[float],
    u: tuple[float, float, float, float, float, float, float],
    h: float,
) -> list[float]:
    """One classical RK4 step of length ``h`` [s], inputs ``u`` held; quaternion renormalised."""
    h2 = 0.5 * h
    k1 = _deriv(c, s, u)
    k2 = _deriv(c, [a + h2 * b for a, b in zip(s, k1, strict=True)], u)
    k3 = _deriv(c, [a + h2 * b for a, b in zip(s, k2, strict=True)], u)
    k4 = _deriv(c, [a + h * b for a, b in zip(s, k3, strict=True)], u)
    h6 = h / 6.0
    out = [
        a + h6 * (b1 + 2.0 * (b2 + b3) + b4)
        for a, b1, b2, b3, b4 in zip(s, k1, k2, k3, k4, strict=True)
    ]
    qw, qx, qy, qz = out[6], out[7], out[8], out[9]
    n = 1.0 / math.sqrt(qw * qw + qx * qx + qy * qy + qz * qz)
    out[6], out[7], out[8], out[9] = qw * n, qx * n, qy * n, qz * n
    return out


def _as_vec(name: str, value: ArrayLike, size: int) -> list[float]:
    arr = np.asarray(value, dtype=np.float64)
    if arr.shape != (size,):
        raise ValueError(f"{name}: expected shape ({size},), got {arr.shape}")
    return [float(v) for v in arr]


def rotor_forces_torques(
    params: VehicleParams, rotor_speed_rad_s: ArrayLike
) -> tuple[float, NDArray[np.float64]]:
    """Collective thrust [N, along -z FRD] and body torque [N m, FRD, shape (3,)] of 4 rotors.

    Thrust kf w^2 per rotor; yaw torque kd w^2 with alternating spin (see ROTOR_LAYOUT).
    """
    w = _as_vec("rotor_speed_rad_s", rotor_speed_rad_s, 4)
    t, tx, ty, tz = _rotor_ft(plant_consts(params), w)
    return t, np.array((tx, ty, tz), dtype=np.float64)


def rigid_body_derivative(
    params: VehicleParams,
    state_vector: ArrayLike,
    rotor_speed: ArrayLike,
    force_dist_ned_n: ArrayLike = (0.0, 0.0, 0.0),
) -> NDArray[np.float64]:
    """d/dt of the (13,) rigid-body state: gravity, rotor thrust along -z body, rotor torques,
    gyroscopic omega x I omega, linear drag, and an external force [N, NED]."""
    c = plant_consts(params)
    s = _as_vec("state_vector", state_vector, STATE_SIZE)
    w = _as_vec("rotor_speed", rotor_speed, 4)
    fd = _as_vec("force_dist_ned_n", force_dist_ned_n, 3)
    return np.array(_deriv(c, s, _inputs(c, _rotor_ft(c, w), fd)), dtype=np.float64)


def rk4_step(
    params: VehicleParams,
    state_vector: ArrayLike,
    rotor_speed: ArrayLike,
    force_dist_ned_n: ArrayLike,
    dt_s: float,
) -> NDArray[np.float64]:
    """Advance the (13,) state by ``dt_s`` [s] with one RK4 step, rotor speeds [rad/s] and the
    external force [N, NED] held; the quaternion is renormalised."""
    if not (math.isfinite(dt_s) and dt_s > 0.0):
        raise ValueError(f"dt_s: must be finite and > 0, got {dt_s!r}")
    c = plant_consts(params)
    s = _as_vec("state_vector", state_vector, STATE_SIZE)
    w = _as_vec("rotor_speed", rotor_speed, 4)
    fd = _as_vec("force_dist_ned_n", force_dist_ned_n, 3)
    return np.array(_rk4(c, s, _inputs(c, _rotor_ft(c, w), fd), dt_s), dtype=np.float64)
