"""A neighbour's predicted motion for the half-space rows (``core.separation``, docs/mpc.md):
along its shared plan, and its velocity without the retreat (``separation_approach_only``)."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

F64 = NDArray[np.float64]
TINY = 1e-9  # a line between the pair shorter than this has no direction


def plan_positions(
    pos_enu_m: F64, plan_dt_s: float, plan_enu_m: F64, t_s: NDArray[np.float64]
) -> F64:
    """(T, 3): a neighbour's shared plan at times t_s after its state (piecewise linear through
    its position at 0 and the plan's points at j plan_dt_s, held after the last)."""
    knots = np.arange(plan_enu_m.shape[0] + 1) * plan_dt_s
    pts = np.vstack([pos_enu_m[None, :], plan_enu_m])
    return np.stack([np.interp(t_s, knots, pts[:, a]) for a in range(3)], axis=1)


def approach_velocity(rel_enu_m: F64, vel_enu_m_s: F64, scale: F64) -> F64:
    """(K, 3): the neighbours' velocities without their component away from the vehicle along
    the line between the pair in the rule's axes (n = E rel / |E rel|, rel = own - neighbour):
    v - min(0, v.n) n. A neighbour that retreats is predicted where it is along that line (its
    retreat may stop: a vehicle back at its slot), one that comes on, at its velocity."""
    n = rel_enu_m * scale
    norm = np.sqrt(np.add.reduce(n * n, axis=1, keepdims=True))
    n = np.where(norm > TINY, n / np.maximum(norm, TINY), 0.0)
    away = np.minimum(np.add.reduce(vel_enu_m_s * n, axis=1, keepdims=True), 0.0)
    out: F64 = vel_enu_m_s - away * n
    return out
