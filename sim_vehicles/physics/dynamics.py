"""6-DOF rigid-body dynamics of a quadrotor: rotor forces, Newton-Euler, RK4.

Frames: world NED (z down), body FRD; ``q_ned_frd`` is (w, x, y, z) with v_ned = R(q) v_frd.
The rigid-body state vector (13,) is ``[pos_ned_m(3), vel_ned_m_s(3), q_ned_frd(4),
omega_frd_rad_s(3)]``. Rotor speeds are inputs held constant over one integration step.

The public functions take and return numpy arrays; each is a thin wrapper over a plain-float
kernel (``_deriv``, ``rk4_kernel``, ``rotor_force_torque``) that ``Airframe`` calls directly,
because numpy's per-call overhead dominates for 3-vectors. ``rk4_kernel`` writes the equations of
``_deriv`` out per stage for speed; a test holds it equal (to rounding) to textbook RK4 of
``_deriv``.
Pure: imports only numpy and the standard library.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from sim_vehicles.physics.params import Frame, VehicleParams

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


def rotor_force_torque(c: PlantConsts, w: Sequence[Any]) -> tuple[Any, Any, Any, Any]:
    """(T [N], tau_x, tau_y, tau_z [N m, FRD]) from rotor speeds w [rad/s] (floats, or arrays
    over vehicles: see fleet.step_many)."""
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


def plant_inputs(
    c: PlantConsts, ft: tuple[Any, Any, Any, Any], fd: Sequence[Any]
) -> tuple[Any, Any, Any, Any, Any, Any, Any]:
    im = c.inv_m
    return (ft[0] * im, ft[1], ft[2], ft[3], fd[0] * im, fd[1] * im, fd[2] * im + c.g)


def rk4_kernel(
    c: PlantConsts,
    s: Sequence[Any],
    u: tuple[Any, Any, Any, Any, Any, Any, Any],
    h: float,
    sqrt: Callable[[Any], Any] = math.sqrt,
) -> list[Any]:
    """One classical RK4 step of length ``h`` [s], inputs ``u`` held; quaternion renormalised.

    Same equations as ``_deriv``, written out per stage on local floats for speed (positions
    do not enter the derivative, so they are integrated from the stage velocities at the end).
    With arrays for the states and inputs and ``sqrt=np.sqrt`` it steps many vehicles at once,
    with the same operations in the same order (so the same bits) per vehicle.
    """
    px, py, pz, vx, vy, vz, qw, qx, qy, qz, wx, wy, wz = s
    a_t, tx, ty, tz, adx, ady, adz = u
    dm = c.drag_over_m
    ixx, iyy, izz = c.ixx, c.iyy, c.izz
    ttx, tty, ttz = tx / ixx, ty / iyy, tz / izz
    gx, gy, gz = (izz - iyy) / ixx, (ixx - izz) / iyy, (iyy - ixx) / izz
    a2 = 2.0 * a_t
    h2 = 0.5 * h

    # Stage 1 at s
    k1vx = -a2 * (qx * qz + qw * qy) + adx - dm * vx
    k1vy = -a2 * (qy * qz - qw * qx) + ady - dm * vy
    k1vz = -a_t * (1.0 - 2.0 * (qx * qx + qy * qy)) + adz - dm * vz
    k1qw = -0.5 * (qx * wx + qy * wy + qz * wz)
    k1qx = 0.5 * (qw * wx + qy * wz - qz * wy)
    k1qy = 0.5 * (qw * wy + qz * wx - qx * wz)
    k1qz = 0.5 * (qw * wz + qx * wy - qy * wx)
    k1wx = ttx - gx * wy * wz
    k1wy = tty - gy * wz * wx
    k1wz = ttz - gz * wx * wy

    # Stage 2 at s + h/2 k1
    v2x, v2y, v2z = vx + h2 * k1vx, vy + h2 * k1vy, vz + h2 * k1vz
    q2w, q2x, q2y, q2z = qw + h2 * k1qw, qx + h2 * k1qx, qy + h2 * k1qy, qz + h2 * k1qz
    w2x, w2y, w2z = wx + h2 * k1wx, wy + h2 * k1wy, wz + h2 * k1wz
    k2vx = -a2 * (q2x * q2z + q2w * q2y) + adx - dm * v2x
    k2vy = -a2 * (q2y * q2z - q2w * q2x) + ady - dm * v2y
    k2vz = -a_t * (1.0 - 2.0 * (q2x * q2x + q2y * q2y)) + adz - dm * v2z
    k2qw = -0.5 * (q2x * w2x + q2y * w2y + q2z * w2z)
    k2qx = 0.5 * (q2w * w2x + q2y * w2z - q2z * w2y)
    k2qy = 0.5 * (q2w * w2y + q2z * w2x - q2x * w2z)
    k2qz = 0.5 * (q2w * w2z + q2x * w2y - q2y * w2x)
    k2wx = ttx - gx * w2y * w2z
    k2wy = tty - gy * w2z * w2x
    k2wz = ttz - gz * w2x * w2y

    # Stage 3 at s + h/2 k2
    v3x, v3y, v3z = vx + h2 * k2vx, vy + h2 * k2vy, vz + h2 * k2vz
    q3w, q3x, q3y, q3z = qw + h2 * k2qw, qx + h2 * k2qx, qy + h2 * k2qy, qz + h2 * k2qz
    w3x, w3y, w3z = wx + h2 * k2wx, wy + h2 * k2wy, wz + h2 * k2wz
    k3vx = -a2 * (q3x * q3z + q3w * q3y) + adx - dm * v3x
    k3vy = -a2 * (q3y * q3z - q3w * q3x) + ady - dm * v3y
    k3vz = -a_t * (1.0 - 2.0 * (q3x * q3x + q3y * q3y)) + adz - dm * v3z
    k3qw = -0.5 * (q3x * w3x + q3y * w3y + q3z * w3z)
    k3qx = 0.5 * (q3w * w3x + q3y * w3z - q3z * w3y)
    k3qy = 0.5 * (q3w * w3y + q3z * w3x - q3x * w3z)
    k3qz = 0.5 * (q3w * w3z + q3x * w3y - q3y * w3x)
    k3wx = ttx - gx * w3y * w3z
    k3wy = tty - gy * w3z * w3x
    k3wz = ttz - gz * w3x * w3y

    # Stage 4 at s + h k3
    v4x, v4y, v4z = vx + h * k3vx, vy + h * k3vy, vz + h * k3vz
    q4w, q4x, q4y, q4z = qw + h * k3qw, qx + h * k3qx, qy + h * k3qy, qz + h * k3qz
    w4x, w4y, w4z = wx + h * k3wx, wy + h * k3wy, wz + h * k3wz
    k4vx = -a2 * (q4x * q4z + q4w * q4y) + adx - dm * v4x
    k4vy = -a2 * (q4y * q4z - q4w * q4x) + ady - dm * v4y
    k4vz = -a_t * (1.0 - 2.0 * (q4x * q4x + q4y * q4y)) + adz - dm * v4z
    k4qw = -0.5 * (q4x * w4x + q4y * w4y + q4z * w4z)
    k4qx = 0.5 * (q4w * w4x + q4y * w4z - q4z * w4y)
    k4qy = 0.5 * (q4w * w4y + q4z * w4x - q4x * w4z)
    k4qz = 0.5 * (q4w * w4z + q4x * w4y - q4y * w4x)
    k4wx = ttx - gx * w4y * w4z
    k4wy = tty - gy * w4z * w4x
    k4wz = ttz - gz * w4x * w4y

    h6 = h / 6.0
    nw = qw + h6 * (k1qw + 2.0 * (k2qw + k3qw) + k4qw)
    nx = qx + h6 * (k1qx + 2.0 * (k2qx + k3qx) + k4qx)
    ny = qy + h6 * (k1qy + 2.0 * (k2qy + k3qy) + k4qy)
    nz = qz + h6 * (k1qz + 2.0 * (k2qz + k3qz) + k4qz)
    n = 1.0 / sqrt(nw * nw + nx * nx + ny * ny + nz * nz)
    return [
        px + h6 * (vx + 2.0 * (v2x + v3x) + v4x),
        py + h6 * (vy + 2.0 * (v2y + v3y) + v4y),
        pz + h6 * (vz + 2.0 * (v2z + v3z) + v4z),
        vx + h6 * (k1vx + 2.0 * (k2vx + k3vx) + k4vx),
        vy + h6 * (k1vy + 2.0 * (k2vy + k3vy) + k4vy),
        vz + h6 * (k1vz + 2.0 * (k2vz + k3vz) + k4vz),
        nw * n,
        nx * n,
        ny * n,
        nz * n,
        wx + h6 * (k1wx + 2.0 * (k2wx + k3wx) + k4wx),
        wy + h6 * (k1wy + 2.0 * (k2wy + k3wy) + k4wy),
        wz + h6 * (k1wz + 2.0 * (k2wz + k3wz) + k4wz),
    ]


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
    t, tx, ty, tz = rotor_force_torque(plant_consts(params), w)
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
    return np.array(_deriv(c, s, plant_inputs(c, rotor_force_torque(c, w), fd)), dtype=np.float64)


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
    return np.array(
        rk4_kernel(c, s, plant_inputs(c, rotor_force_torque(c, w), fd), dt_s), dtype=np.float64
    )
