"""Translational model of the paper, eqs (13)-(29), with the vehicle's inner loop.

State x = [rx vx ry vy rz vz] (ENU, m and m/s), input u = f/m - [0 0 g] (m/s^2), output y = r.

The inner loop (docs/mpc.md): the realised acceleration a_a of each axis with tau_a > 0 follows
the command through a first-order lag, a_a' = (w_a - a_a) / tau_a, and the command w reaches it
d control steps late, w(k) = u(k - d). The augmented state is
x = [rx vx ry vy rz vz | a_a for each lagged axis | u(k-d) .. u(k-1)], discretised exactly (ZOH);
with tau = 0 and d = 0 it is the paper's x and (20)-(21) unchanged.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
from numpy.typing import NDArray

F64 = NDArray[np.float64]


def continuous_model() -> tuple[F64, F64, F64]:
    """A (15), B (16), C (18) of x' = A x + B u, y = C x."""
    A = np.zeros((6, 6))
    B = np.zeros((6, 3))
    C = np.zeros((3, 6))
    for a in range(3):
        A[2 * a, 2 * a + 1] = 1.0
        B[2 * a + 1, a] = 1.0
        C[a, 2 * a] = 1.0
    return A, B, C


def discretise(ts_s: float) -> tuple[F64, F64, F64]:
    """Ad (20), Bd (21), Cd of (19).

    The paper calls them Euler matrices; Bd's Ts^2/2 entries make them the exact zero-order-hold
    discretisation, which here is a finite series because A is nilpotent (A^2 = 0):
    Ad = I + A Ts, Bd = (I Ts + A Ts^2 / 2) B.
    """
    A, B, C = continuous_model()
    Ad = np.eye(6) + A * ts_s
    Bd = (np.eye(6) * ts_s + A * ts_s**2 / 2.0) @ B
    return Ad, Bd, C.copy()


NO_LAG: tuple[float, float, float] = (0.0, 0.0, 0.0)


def lag_coefficients(ts_s: float, tau_s: float) -> tuple[float, float, float, float, float]:
    """One axis of [r v a]' = [v, a, (w - a) / tau] over Ts, w held (exact ZOH); alpha = e^-Ts/tau:
    a+ = alpha a + (1 - alpha) w; v+ = v + c_va a + c_vw w; r+ = r + Ts v + c_ra a + c_rw w.

    Returns (alpha, c_va, c_vw, c_ra, c_rw), from a(t) = w + (a0 - w) e^(-t/tau) integrated.
    """
    one_m_alpha = -math.expm1(-ts_s / tau_s)  # 1 - alpha without cancellation
    c_va = tau_s * one_m_alpha
    c_ra = tau_s * ts_s - tau_s * c_va
    return 1.0 - one_m_alpha, c_va, ts_s - c_va, c_ra, ts_s**2 / 2.0 - c_ra


def lagged_model(
    ts_s: float, tau_s: tuple[float, float, float] = NO_LAG, delay_steps: int = 0
) -> tuple[F64, F64, F64]:
    """Ad, Bd, Cd of x(k+1) = Ad x(k) + Bd u(k) for the augmented state (module docstring).

    tau = 0 on every axis and d = 0 return :func:`discretise` itself (the paper's (20)-(21)).
    """
    if delay_steps == 0 and all(t == 0.0 for t in tau_s):
        return discretise(ts_s)
    lagged = [a for a in range(3) if tau_s[a] > 0.0]
    nl, d = len(lagged), delay_steps
    nx = 6 + nl + 3 * d
    Ad = np.zeros((nx, nx))
    Bd = np.zeros((nx, 3))
    # Where the plant's input w(k) comes from: u(k) itself (d = 0) or the buffer's u(k - d).
    W = Bd if d == 0 else Ad
    w0 = 0 if d == 0 else 6 + nl  # column of w_x in W
    for a in range(3):
        r, v = 2 * a, 2 * a + 1
        Ad[r, r] = Ad[v, v] = 1.0
        Ad[r, v] = ts_s
        if tau_s[a] > 0.0:
            i = 6 + lagged.index(a)
            alpha, c_va, c_vw, c_ra, c_rw = lag_coefficients(ts_s, tau_s[a])
            Ad[i, i] = alpha
            Ad[v, i], Ad[r, i] = c_va, c_ra
            W[i, w0 + a], W[v, w0 + a], W[r, w0 + a] = 1.0 - alpha, c_vw, c_rw
        else:  # (20)-(21)
            W[v, w0 + a], W[r, w0 + a] = ts_s, ts_s**2 / 2.0
    if d > 0:  # the buffer shifts by one command per step; u(k) enters at its end
        b0 = 6 + nl
        for j in range(3 * (d - 1)):
            Ad[b0 + j, b0 + 3 + j] = 1.0
        Bd[nx - 3 :, :] = np.eye(3)
    Cd = np.zeros((3, nx))
    Cd[:, :6] = continuous_model()[2]
    return Ad, Bd, Cd


def incremental_model(
    ts_s: float, tau_s: tuple[float, float, float] = NO_LAG, delay_steps: int = 0
) -> tuple[F64, F64, F64]:
    """Incremental-input form (22)-(26): xi = [dx; y] (nx + 3), A = [[Ad, 0], [Cd Ad, I3]],
    B = [Bd; Cd Bd], C = [0 I3]; nx = 6 for the paper's model (xi of 9)."""
    Ad, Bd, Cd = lagged_model(ts_s, tau_s, delay_steps)
    nx = Ad.shape[0]
    A = np.zeros((nx + 3, nx + 3))
    A[:nx, :nx] = Ad
    A[nx:, :nx] = Cd @ Ad
    A[nx:, nx:] = np.eye(3)
    B = np.vstack([Bd, Cd @ Bd])
    C = np.hstack([np.zeros((3, nx)), np.eye(3)])
    return A, B, C


def prediction_matrices(
    ts_s: float,
    horizon_n: int,
    control_horizon_m: int,
    tau_s: tuple[float, float, float] = NO_LAG,
    delay_steps: int = 0,
) -> tuple[F64, F64]:
    """G (3N x 3M) of (28) and Phi (3N x dim xi) with F = Phi xi(k) of (29).

    Block (i, j) of G (1-based) is C A^(i-j) B for j <= i and zero above: Delta u is zero after M.
    """
    A, B, C = incremental_model(ts_s, tau_s, delay_steps)
    n, m = horizon_n, control_horizon_m
    # CA_pow[p] = C A^p for p = 0..N
    CA_pow = [C]
    for _ in range(n):
        CA_pow.append(CA_pow[-1] @ A)
    G = np.zeros((3 * n, 3 * m))
    Phi = np.zeros((3 * n, A.shape[0]))
    for i in range(1, n + 1):
        Phi[3 * (i - 1) : 3 * i, :] = CA_pow[i]
        for j in range(1, min(i, m) + 1):
            G[3 * (i - 1) : 3 * i, 3 * (j - 1) : 3 * j] = CA_pow[i - j] @ B
    return G, Phi


def incremental_state(
    pos_m: F64,
    vel_m_s: F64,
    prev_pos_m: F64,
    prev_vel_m_s: F64,
    inner_delta: F64 | None = None,
) -> F64:
    """xi(k) = [x(k) - x(k-1); y(k)] of (23), from two measured states (ENU) and, for the
    augmented x, the increment of its inner-loop states (``InnerLoopObserver.increment``)."""
    r, v = np.asarray(pos_m, dtype=np.float64).tolist(), np.asarray(vel_m_s).tolist()
    rp, vp = np.asarray(prev_pos_m).tolist(), np.asarray(prev_vel_m_s).tolist()
    return incremental_state_floats(r, v, rp, vp, inner_delta)


def incremental_state_floats(
    r: Sequence[float],
    v: Sequence[float],
    rp: Sequence[float],
    vp: Sequence[float],
    inner_delta: F64 | None = None,
) -> F64:
    """:func:`incremental_state` from floats: one array built instead of five (the same IEEE
    subtractions as on arrays)."""
    dx = [r[0] - rp[0], v[0] - vp[0], r[1] - rp[1], v[1] - vp[1], r[2] - rp[2], v[2] - vp[2]]
    if inner_delta is None or inner_delta.size == 0:
        return np.array(dx + list(r), dtype=np.float64)
    return np.concatenate([dx, inner_delta, r])


def interleave(pos_m: F64, vel_m_s: F64) -> F64:
    """[rx vx ry vy rz vz] from position and velocity 3-vectors."""
    return np.array([pos_m[0], vel_m_s[0], pos_m[1], vel_m_s[1], pos_m[2], vel_m_s[2]])
