"""Thrust magnitude and attitude commands from the MPC's input, eqs (36)-(38).

u (m/s^2, ENU) -> f = m [ux, uy, uz + g] (36) -> |f| (37), tilt phi (2), Euler axis e (38)
-> DCM R_enu_flu (principal rotation (phi, e), then the chosen heading) -> q_enu_flu (w, x, y, z).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from mavformation.core.frames import dcm_to_quat_floats, quat_to_dcm

F64 = NDArray[np.float64]


@dataclass(frozen=True)
class ThrustAttitude:
    thrust_n: float  # |f| (37)
    tilt_rad: float  # phi (2)
    axis_enu: F64  # e (38), unit; x-axis by convention when f is vertical (phi = 0)
    R_enu_flu: F64  # 3x3, body FLU -> world ENU; its third column is f / |f|
    q_enu_flu: F64  # (w, x, y, z)


def thrust_vector_n(u_enu_m_s2: ArrayLike, mass_kg: float, g_m_s2: float) -> F64:
    """f = m [ux, uy, uz + g] (36)."""
    u = np.asarray(u_enu_m_s2, dtype=np.float64)
    return mass_kg * np.array([u[0], u[1], u[2] + g_m_s2])


def axis_angle_dcm(axis: F64, angle_rad: float) -> F64:
    """DCM of the principal rotation (angle, axis) (Rodrigues): v_world = R v_body."""
    ex, ey, ez = (float(v) for v in axis)
    return np.array(_axis_angle_rows(ex, ey, ez, angle_rad)).reshape(3, 3)


def _axis_angle_rows(ex: float, ey: float, ez: float, angle_rad: float) -> tuple[float, ...]:
    """R = I cos + (1 - cos) e e^T + sin [e]x, row-major, on floats (numpy costs more than the
    arithmetic for a 3x3)."""
    c, s = math.cos(angle_rad), math.sin(angle_rad)
    t = 1.0 - c
    return (
        c + t * (ex * ex), t * (ex * ey) - s * ez, t * (ex * ez) + s * ey,
        t * (ey * ex) + s * ez, c + t * (ey * ey), t * (ey * ez) - s * ex,
        t * (ez * ex) - s * ey, t * (ez * ey) + s * ex, c + t * (ez * ez),
    )  # fmt: skip


def _mul33(a: tuple[float, ...], b: tuple[float, ...]) -> tuple[float, ...]:
    """Row-major 3x3 product a b."""
    return tuple(
        a[3 * i] * b[j] + a[3 * i + 1] * b[3 + j] + a[3 * i + 2] * b[6 + j]
        for i in range(3)
        for j in range(3)
    )


def attitude_from_input(
    u_enu_m_s2: ArrayLike, mass_kg: float, g_m_s2: float, heading_enu_rad: float = 0.0
) -> ThrustAttitude:
    """Eqs (36)-(38); heading 0 is the paper's zero-heading choice (body x East when level)."""
    ux, uy, uz = np.asarray(u_enu_m_s2, dtype=np.float64).tolist()
    thrust, tilt, ex, ey, R = _attitude_rows(ux, uy, uz, mass_kg, g_m_s2, heading_enu_rad)
    return ThrustAttitude(
        thrust,
        tilt,
        np.array([ex, ey, 0.0]),
        np.array(R).reshape(3, 3),
        np.array(dcm_to_quat_floats(R)),
    )


def thrust_and_quat(
    ux: float, uy: float, uz: float, mass_kg: float, g_m_s2: float, heading_enu_rad: float
) -> tuple[float, float, tuple[float, float, float, float]]:
    """(|f|, phi, q_enu_flu) of :func:`attitude_from_input` on floats (the per-step path)."""
    thrust, tilt, _, _, R = _attitude_rows(ux, uy, uz, mass_kg, g_m_s2, heading_enu_rad)
    return thrust, tilt, dcm_to_quat_floats(R)


def _attitude_rows(
    ux: float, uy: float, uz: float, mass_kg: float, g_m_s2: float, heading_enu_rad: float
) -> tuple[float, float, float, float, tuple[float, ...]]:
    """|f| (37), phi (2), e_x, e_y (38) and R_enu_flu row-major, from u on floats."""
    fx, fy, fz = mass_kg * ux, mass_kg * uy, mass_kg * (uz + g_m_s2)  # f (36)
    thrust = math.sqrt(fx * fx + fy * fy + fz * fz)  # |f| (37)
    if thrust <= 0.0:
        raise ValueError("thrust vector is zero: no attitude defined")
    # phi = acos(fz / |f|) (2), computed as atan2 to keep precision near phi = 0
    fxy = math.hypot(fx, fy)
    tilt = math.atan2(fxy, fz)
    # e = Z x f_xy / |Z x f_xy| (38); Z x [fx, fy, 0] = [-fy, fx, 0]
    ex, ey = (-fy / fxy, fx / fxy) if fxy > 0.0 else (1.0, 0.0)
    R = _axis_angle_rows(ex, ey, 0.0, tilt)
    if heading_enu_rad != 0.0:
        R = _mul33(R, _axis_angle_rows(0.0, 0.0, 1.0, heading_enu_rad))
    return thrust, tilt, ex, ey, R


def input_from_attitude(
    thrust_n: float, q_enu_flu: ArrayLike, mass_kg: float, g_m_s2: float
) -> F64:
    """Inverse of (36)-(38): the acceleration input u that a thrust along body z produces."""
    f = thrust_n * quat_to_dcm(q_enu_flu)[:, 2]
    return np.asarray(f / mass_kg - np.array([0.0, 0.0, g_m_s2]), dtype=np.float64)


def saturate_input(
    u_enu_m_s2: ArrayLike,
    mass_kg: float,
    g_m_s2: float,
    phi_max_rad: float,
    f_min_n: float,
    f_max_n: float,
) -> tuple[F64, bool]:
    """Last line of defence: the nearest-in-spirit u inside the true cone and magnitude limits.

    fz is clipped to [f_min, f_max cos(phi_max)], then f_xy shortened to fz tan(phi_max).
    Returns (u, whether anything was changed). The QP's hard rows already keep u inside the
    inscribed pyramid, so this acts only on solver tolerance or on a fallback command.
    """
    ux, uy, uz = np.asarray(u_enu_m_s2, dtype=np.float64).tolist()
    x, y, z, changed = saturate_floats(ux, uy, uz, mass_kg, g_m_s2, phi_max_rad, f_min_n, f_max_n)
    return np.array([x, y, z]), changed


def saturate_floats(
    ux: float,
    uy: float,
    uz: float,
    mass_kg: float,
    g_m_s2: float,
    phi_max_rad: float,
    f_min_n: float,
    f_max_n: float,
) -> tuple[float, float, float, bool]:
    """:func:`saturate_input` on floats: (ux, uy, uz, changed)."""
    fx, fy, fz0 = mass_kg * ux, mass_kg * uy, mass_kg * (uz + g_m_s2)  # (36)
    fz = min(max(fz0, f_min_n), f_max_n * math.cos(phi_max_rad))
    fxy = math.hypot(fx, fy)
    fxy_max = fz * math.tan(phi_max_rad)
    scale = fxy_max / fxy if fxy > fxy_max else 1.0
    changed = bool(scale < 1.0 or fz != fz0)
    return (fx * scale) / mass_kg, (fy * scale) / mass_kg, fz / mass_kg - g_m_s2, changed
