"""Translational model of the paper, eqs (13)-(29).

State x = [rx vx ry vy rz vz] (ENU, m and m/s), input u = f/m - [0 0 g] (m/s^2), output y = r.
"""

from __future__ import annotations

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


def incremental_model(ts_s: float) -> tuple[F64, F64, F64]:
    """Incremental-input form (22)-(26): xi = [dx; y] (9), A (9x9), B (9x3), C = [0 I3]."""
    Ad, Bd, Cd = discretise(ts_s)
    A = np.zeros((9, 9))
    A[:6, :6] = Ad
    A[6:, :6] = Cd @ Ad
    A[6:, 6:] = np.eye(3)
    B = np.vstack([Bd, Cd @ Bd])
    C = np.hstack([np.zeros((3, 6)), np.eye(3)])
    return A, B, C


def prediction_matrices(ts_s: float, horizon_n: int, control_horizon_m: int) -> tuple[F64, F64]:
    """G (3N x 3M) of (28) and Phi (3N x 9) with F = Phi xi(k) of (29).

    Block (i, j) of G (1-based) is C A^(i-j) B for j <= i and zero above: Delta u is zero after M.
    """
    A, B, C = incremental_model(ts_s)
    n, m = horizon_n, control_horizon_m
    # CA_pow[p] = C A^p for p = 0..N
    CA_pow = [C]
    for _ in range(n):
        CA_pow.append(CA_pow[-1] @ A)
    G = np.zeros((3 * n, 3 * m))
    Phi = np.zeros((3 * n, 9))
    for i in range(1, n + 1):
        Phi[3 * (i - 1) : 3 * i, :] = CA_pow[i]
        for j in range(1, min(i, m) + 1):
            G[3 * (i - 1) : 3 * i, 3 * (j - 1) : 3 * j] = CA_pow[i - j] @ B
    return G, Phi


def incremental_state(pos_m: F64, vel_m_s: F64, prev_pos_m: F64, prev_vel_m_s: F64) -> F64:
    """xi(k) = [x(k) - x(k-1); y(k)] of (23), from two measured states (ENU)."""
    x = interleave(pos_m, vel_m_s)
    x_prev = interleave(prev_pos_m, prev_vel_m_s)
    return np.concatenate([x - x_prev, pos_m])


def interleave(pos_m: F64, vel_m_s: F64) -> F64:
    """[rx vx ry vy rz vz] from position and velocity 3-vectors."""
    return np.array([pos_m[0], vel_m_s[0], pos_m[1], vel_m_s[1], pos_m[2], vel_m_s[2]])
