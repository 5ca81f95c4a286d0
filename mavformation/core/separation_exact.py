"""The half-space rows' multipliers read from the QP itself (docs/mpc.md, "Exact penalty of the
half-space rows"): a vehicle at rest, held at its neighbours' planes (cylinders of radius d),
with its reference e metres beyond them along +x. DAQP's duals give each neighbour's multiplier
sum Lambda_j, the cost the QP gains per metre of violating that neighbour's rows, and
sum_s c_s lambda_js, what its slack carries (c_s: the slack's share of the row at step k+s); the
slack's weight keeps the rows exact while it exceeds the latter (<= Lambda_j).
``tools/exact_penalty.py`` prints them.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np
from numpy.typing import NDArray

from mavformation.core.mpc import FormationMpc
from mavformation.core.params import MpcConfig
from mavformation.core.qp_backends import QpBackend, QpResult
from mavformation.core.separation import (
    SeparationPlanner,
    exact_penalty_per_m2,
    slack_coefficients,
)

F64 = NDArray[np.float64]


@dataclass
class _Recording:
    """A solver that keeps its last result (the duals)."""

    inner: QpBackend
    last: list[QpResult] = field(default_factory=list)

    def solve(self, q: F64, l: F64, u: F64) -> QpResult:
        res = self.inner.solve(q, l, u)
        self.last[:] = [res]
        return res


@dataclass(frozen=True)
class Blocked:
    multiplier_per_neighbour: F64  # Lambda_j: the rows' multiplier sum, per m of violation
    # sum_s c_s lambda_js: the multiplier sigma_j carries (its weight keeps the rows exact above it)
    slack_multiplier_per_neighbour: F64
    slack_m: F64  # sigma_j of the soft optimum
    weight_per_m: float  # the slack weight the QP used
    row_gap_m: F64  # (K, S): how far the solved plan lies inside each row (<= 0: met)


def around(theta_deg: float, d_m: float = 1.0, z_m: float = 2.0) -> list[list[float]]:
    """Two neighbours d away at +-theta from the pull (+x): a wedge."""
    t = math.radians(theta_deg)
    return [
        [d_m * math.cos(t), d_m * math.sin(t), z_m],
        [d_m * math.cos(t), -d_m * math.sin(t), z_m],
    ]


def blocked(
    cfg: MpcConfig, e_m: float, neighbours_enu_m: list[list[float]], derived: bool,
    d_m: float = 1.0, z_m: float = 2.0, neighbours_vel_enu_m_s: list[list[float]] | None = None,
) -> Blocked:  # fmt: skip
    """The vehicle at [0, 0, z] at rest, D = [d, d, 0] to each neighbour, its reference at
    [e, 0, z] over the horizon; ``derived``: the per-step weight of ``exact_penalty_per_m2``;
    ``neighbours_vel_enu_m_s``: the neighbours predicted at these velocities (else held)."""
    cfg = replace(cfg, solver="daqp", separation_rule="halfspace")
    k = len(neighbours_enu_m)
    mpc = FormationMpc(cfg, k)
    rec = _Recording(mpc.backend)
    mpc.backend = rec
    ids = tuple(range(2, 2 + k))
    weight = exact_penalty_per_m2(cfg.eta, cfg.horizon_n) if derived else 0.0
    planner = SeparationPlanner(
        ids, cfg.horizon_n, cfg.ts_s, cfg.separation_rows_per_neighbour, cfg.deadlock_after_s,
        math.radians(cfg.deadlock_turn_deg), cfg.deadlock_progress_m, cfg.deadlock_release_m,
        weight,
    )  # fmt: skip
    own = np.array([0.0, 0.0, z_m])
    ref = np.tile([e_m, 0.0, z_m], (cfg.horizon_n, 1))
    vel = np.zeros((k, 3)) if neighbours_vel_enu_m_s is None else np.array(neighbours_vel_enu_m_s)
    rows = planner.rows(
        0.0, own, ref[0], ids, np.array(neighbours_enu_m, dtype=np.float64), vel, np.zeros(k),
        np.tile([d_m, d_m, 0.0], (k, 1)), cfg.neighbour_extrapolation_s,
    )  # fmt: skip
    xi = np.zeros(mpc.qp.Phi.shape[1])
    xi[-3:] = own  # at rest: Delta x = 0, y = the position (and no lagged state)
    step = mpc.solve(xi, np.zeros(3), ref, np.full(3, -np.inf), np.full(3, np.inf), rows)
    sep = mpc.separation_block
    res = rec.last[0]
    if sep is None or res.x is None or res.y is None:
        raise RuntimeError("blocked: the solver gave no solution or no duals")
    # l <= A x rows: DAQP's (OSQP's) multiplier is <= 0 on an active lower bound. Rows of steps
    # the plan cannot move (within the model's delay) duplicate sigma_j >= 0 there: their share
    # of the multiplier is arbitrary, and they are left out.
    moves = np.abs(sep.gw).sum(axis=(1, 2)) > 0.0
    lam_s = -res.y[sep.row0 : sep.row0 + sep.n_rows].reshape(k, -1)[:, moves]
    c_s = slack_coefficients(sep.steps, cfg.horizon_n, cfg.separation_slack_exponent)[moves]
    sigma = res.x[sep.slack0 : sep.slack0 + k]
    ys = step.predicted_y_enu_m.reshape(-1, 3)[sep.steps - 1]
    gap = rows.rhs_m - np.einsum("ksa,sa->ks", rows.normal_enu, ys)
    weight = max(cfg.slack_weight_per_m, rows.slack_weight_per_m)
    return Blocked(lam_s.sum(axis=1), lam_s @ c_s, sigma, weight, gap)
