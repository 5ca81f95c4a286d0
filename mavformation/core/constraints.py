"""Constraints of Problems 1 and 2 in terms of Delta U (the MPC's decision variable).

- Thrust cone phi <= phi_max (2) replaced by an inscribed n-faced pyramid, and the magnitude
  f_min <= |f| <= f_max implied by f_min <= fz <= f_max cos(phi_max) inside it (hard rows).
- Position box r_min <= y <= r_max and collision avoidance (4)-(12), (30)-(34) (soft rows): every
  neighbour's rows act on the same predicted output coordinates y_a(k+s) = G_row Delta U + F_row,
  so they merge into one lower and one upper bound per axis (l = max, u = min) and the QP size does
  not depend on the number of neighbours.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

F64 = NDArray[np.float64]


def pyramid_faces(n_faces: int, phi_max_rad: float) -> F64:
    """Rows a_i with a_i . f <= 0: cos(th_i) fx + sin(th_i) fy - tan(phi_max) cos(pi/n) fz <= 0.

    The regular n-gon inscribed in the cone's circle of radius fz tan(phi_max) has apothem
    fz tan(phi_max) cos(pi/n), so every f satisfying all rows has tilt <= phi_max.
    """
    th = 2.0 * np.pi * np.arange(n_faces) / n_faces
    k = math.tan(phi_max_rad) * math.cos(math.pi / n_faces)
    return np.column_stack([np.cos(th), np.sin(th), -k * np.ones(n_faces)])


def cumulative_input_matrix(control_horizon_m: int) -> F64:
    """S (3M x 3M): block row t sums Delta u_0..Delta u_t, so u(k+t) = u(k-1) + S_t Delta U."""
    m = control_horizon_m
    return np.asarray(np.kron(np.tril(np.ones((m, m))), np.eye(3)), dtype=np.float64)


@dataclass(frozen=True)
class ThrustRows:
    """Hard rows  lo(u_prev) <= A_thrust Delta U <= hi(u_prev)  for the M control steps."""

    A: F64  # (M (n + 1)) x 3M
    faces: F64  # n x 3
    mass_kg: float
    g_m_s2: float
    fz_min_n: float
    fz_max_n: float
    control_horizon_m: int

    def bounds(self, u_prev_enu_m_s2: F64) -> tuple[F64, F64]:
        """Row bounds given u(k-1); a row is m a^T (u_prev + S_t dU + g e3)."""
        f_prev = self.mass_kg * (u_prev_enu_m_s2 + np.array([0.0, 0.0, self.g_m_s2]))
        n = self.faces.shape[0]
        face_hi = -(self.faces @ f_prev)  # a_i^T m S_t dU <= -a_i^T f_prev
        fz_lo = self.fz_min_n - f_prev[2]
        fz_hi = self.fz_max_n - f_prev[2]
        lo_step = np.concatenate([np.full(n, -np.inf), [fz_lo]])
        hi_step = np.concatenate([face_hi, [fz_hi]])
        return np.tile(lo_step, self.control_horizon_m), np.tile(hi_step, self.control_horizon_m)

    def bounds_into(self, u_prev_enu_m_s2: F64, lo: F64, hi: F64) -> None:
        """:meth:`bounds` written in place into ``lo``, ``hi`` of shape (M, n + 1): one row per
        control step (views of the QP's l and u)."""
        m = self.mass_kg
        ux, uy, uz = np.asarray(u_prev_enu_m_s2, dtype=np.float64).tolist()
        fz_prev = m * (uz + self.g_m_s2)
        f_prev = np.array([m * ux, m * uy, fz_prev])  # m (u_prev + g e3)
        lo[:, :-1] = -np.inf
        hi[:, :-1] = -(self.faces @ f_prev)  # a_i^T m S_t dU <= -a_i^T f_prev
        lo[:, -1] = self.fz_min_n - fz_prev
        hi[:, -1] = self.fz_max_n - fz_prev


def thrust_rows(
    control_horizon_m: int,
    n_faces: int,
    phi_max_rad: float,
    f_min_n: float,
    f_max_n: float,
    mass_kg: float,
    g_m_s2: float,
) -> ThrustRows:
    faces = pyramid_faces(n_faces, phi_max_rad)
    per_step = mass_kg * np.vstack([faces, [[0.0, 0.0, 1.0]]])  # (n + 1) x 3, acting on f / m
    S = cumulative_input_matrix(control_horizon_m)
    m = control_horizon_m
    A = np.vstack([per_step @ S[3 * t : 3 * t + 3, :] for t in range(m)])
    return ThrustRows(
        A=A,
        faces=faces,
        mass_kg=mass_kg,
        g_m_s2=g_m_s2,
        fz_min_n=f_min_n,
        fz_max_n=f_max_n * math.cos(phi_max_rad),
        control_horizon_m=m,
    )


@dataclass(frozen=True)
class ActiveCollision:
    """One neighbour's measured state and safety distance D, for this step."""

    neighbour_id: int
    pos_enu_m: F64
    d_m: F64
    vel_enu_m_s: F64 | None = None  # used only by neighbour_motion_bounds
    age_s: float = 0.0  # how old the measurement is at the own step's time


def neighbour_motion_bounds(
    own_pos_enu_m: F64,
    neighbours: Sequence[ActiveCollision],
    horizon_s: F64,
    max_extrapolation_s: float,
    zero_axis_rule: str = "ignore",
) -> tuple[F64, F64]:
    """Like :func:`collision_bounds`, with each neighbour moving at its measured velocity.

    An extension of the paper (which holds r_j constant over the horizon): row s bounds
    y_i,a(k+s) against r_j,a + v_j,a t_s with t_s = age + s Ts clipped to max_extrapolation_s.
    The side of each axis is still chosen from the measured positions, as in (4)-(12).
    Returns (lo, hi), each (N, 3).
    """
    n = horizon_s.shape[0]
    lo = np.full((n, 3), -np.inf)
    hi = np.full((n, 3), np.inf)
    for nb in neighbours:
        vel = np.zeros(3) if nb.vel_enu_m_s is None else nb.vel_enu_m_s
        t = np.clip(nb.age_s + horizon_s, 0.0, max_extrapolation_s)
        for a in range(3):
            d = float(nb.d_m[a])
            if d == 0.0 and zero_axis_rule == "ignore":
                continue
            r = nb.pos_enu_m[a] + vel[a] * t
            if own_pos_enu_m[a] - nb.pos_enu_m[a] > 0.0:
                lo[:, a] = np.maximum(lo[:, a], r + d)
            else:
                hi[:, a] = np.minimum(hi[:, a], r - d)
    return lo, hi


def collision_bounds(
    own_pos_enu_m: F64,
    neighbours: Sequence[ActiveCollision],
    zero_axis_rule: str = "ignore",
) -> tuple[F64, F64]:
    """Merged per-axis bounds on the predicted output, from (4)-(12) with measured positions.

    For neighbour j and axis a: if r_i,a - r_j,a > 0 then y_i,a >= r_j,a + d_a, otherwise
    y_i,a <= r_j,a - d_a, over the whole horizon (the neighbour held at its measured position).
    Axes with d_a = 0 are skipped under "ignore"; "order" keeps the literal rule (no overtaking).
    Returns (lo, hi), each (3,), -inf/+inf where unconstrained.
    """
    lo = np.full(3, -np.inf)
    hi = np.full(3, np.inf)
    for nb in neighbours:
        for a in range(3):
            d = float(nb.d_m[a])
            if d == 0.0 and zero_axis_rule == "ignore":
                continue
            if own_pos_enu_m[a] - nb.pos_enu_m[a] > 0.0:
                lo[a] = max(lo[a], nb.pos_enu_m[a] + d)
            else:
                hi[a] = min(hi[a], nb.pos_enu_m[a] - d)
    return lo, hi


def per_neighbour_rows(
    own_pos_enu_m: F64, nb: ActiveCollision, zero_axis_rule: str = "ignore"
) -> list[tuple[int, float, float]]:
    """The unmerged rows (axis, lo, hi) of one neighbour, for tests of the merge."""
    out = []
    for a in range(3):
        d = float(nb.d_m[a])
        if d == 0.0 and zero_axis_rule == "ignore":
            continue
        if own_pos_enu_m[a] - nb.pos_enu_m[a] > 0.0:
            out.append((a, float(nb.pos_enu_m[a] + d), math.inf))
        else:
            out.append((a, -math.inf, float(nb.pos_enu_m[a] - d)))
    return out


# ---------------------------------------------------------------- batched forms (the agent's path)
# The same rules on arrays stacked over the K active neighbours, for the per-step path: a fixed
# number of numpy calls instead of a Python loop over neighbours and axes. Equal to the loops
# above (tests/core/test_constraints.py): max/min are exact, r + d is formed in the same order.


def merged_bounds(
    own_pos_enu_m: F64, nb_pos_enu_m: F64, d_m: F64, zero_axis_rule: str = "ignore"
) -> tuple[F64, F64]:
    """:func:`collision_bounds` for neighbours given as (K, 3) positions and distances."""
    above, use = _sides(own_pos_enu_m, nb_pos_enu_m, d_m, zero_axis_rule)
    lo = np.where(above & use, nb_pos_enu_m + d_m, -np.inf).max(axis=0, initial=-np.inf)
    hi = np.where(~above & use, nb_pos_enu_m - d_m, np.inf).min(axis=0, initial=np.inf)
    return lo, hi


def merged_motion_bounds(
    own_pos_enu_m: F64,
    nb_pos_enu_m: F64,
    d_m: F64,
    nb_vel_enu_m_s: F64,
    age_s: F64,
    horizon_s: F64,
    max_extrapolation_s: float,
    zero_axis_rule: str = "ignore",
) -> tuple[F64, F64]:
    """:func:`neighbour_motion_bounds` for neighbours given as (K, 3) positions, distances and
    velocities and (K,) ages; returns (lo, hi), each (N, 3)."""
    above, use = _sides(own_pos_enu_m, nb_pos_enu_m, d_m, zero_axis_rule)
    # Axis-major (3, K, N) so that the long horizon axis is the contiguous one. Rows that do not
    # exist start at -inf (lo) / +inf (hi), which r + v t +- d keeps.
    t = np.minimum(np.maximum(age_s[:, None] + horizon_s, 0.0), max_extrapolation_s)  # (K, N)
    vt = nb_vel_enu_m_s.T[:, :, None] * t  # (3, K, N)
    d = d_m.T[:, :, None]
    r_lo = np.where(above & use, nb_pos_enu_m, -np.inf).T[:, :, None]
    r_hi = np.where(~above & use, nb_pos_enu_m, np.inf).T[:, :, None]
    lo = ((r_lo + vt) + d).max(axis=1, initial=-np.inf)  # (3, N)
    hi = ((r_hi + vt) - d).min(axis=1, initial=np.inf)
    return lo.T, hi.T


def _sides(
    own_pos_enu_m: F64, nb_pos_enu_m: F64, d_m: F64, zero_axis_rule: str
) -> tuple[NDArray[np.bool_], NDArray[np.bool_]]:
    """(K, 3) masks: own vehicle above the neighbour on the axis (4)-(12); the row exists."""
    above = own_pos_enu_m - nb_pos_enu_m > 0.0
    use = d_m != 0.0 if zero_axis_rule == "ignore" else np.ones_like(above)
    return above, use


def dominant_axes(rel_enu_m: F64, d_m: F64) -> F64:
    """The agent's ``dominant_axis`` for (K, 3) rows at once: D kept only on the axis (among
    d_a > 0) with the largest |rel_a| / d_a, the first such axis on ties; zero rows stay zero."""
    pos = d_m > 0.0
    with np.errstate(over="ignore"):  # a tiny d gives inf, as the scalar division does
        ratio = np.where(pos, np.abs(rel_enu_m) / np.where(pos, d_m, 1.0), -np.inf)
    k = np.arange(d_m.shape[0])
    a = ratio.argmax(axis=1)
    out = np.zeros_like(d_m)
    out[k, a] = np.where(pos[k, a], d_m[k, a], 0.0)
    return out
