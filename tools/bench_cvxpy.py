"""The paper's QP written as a CVXPY user would, timed on the same instances as ours.

Variables Delta U (3M) and one slack per axis; the cost (35) and Problem 1/2 rows built from
the same G, F, thrust rows and bounds as mavformation.core.mpc, with cp.Parameter for the
per-step data (DPP: CVXPY compiles once and re-solves). Solver OSQP with our tolerances.
"""

from __future__ import annotations

import time

import cvxpy as cp
import numpy as np

from mavformation.core.mpc import FormationMpc
from mavformation.core.params import MpcConfig


def time_cvxpy(cfg: MpcConfig, instances: list[tuple[np.ndarray, ...]]) -> dict[str, float]:
    mpc = FormationMpc(cfg)
    n, m = cfg.horizon_n, cfg.control_horizon_m
    G, Phi, T = mpc.G, mpc.Phi, mpc.thrust
    du = cp.Variable(3 * m)
    s = cp.Variable(3, nonneg=True)
    F = cp.Parameter(3 * n)
    R = cp.Parameter(3 * n)
    lo_p = cp.Parameter(3 * n)
    t_hi = cp.Parameter(T.A.shape[0])
    t_lo = cp.Parameter(T.A.shape[0])
    y = G @ du + F
    E = np.tile(np.eye(3), (n, 1))
    hi_p = cp.Parameter(3 * n)
    cost = cfg.eta * cp.sum_squares(y - R) + cfg.rho * cp.sum_squares(du)
    cost += cfg.slack_weight_per_m * cp.sum(s) + 0.5 * cfg.slack_quad_weight * cp.sum_squares(s)
    cons = [
        y + E @ s >= lo_p,
        y - E @ s <= hi_p,
        T.A @ du <= t_hi,
        T.A @ du >= t_lo,
        cp.abs(du) <= cfg.delta_u_max_m_s2,
    ]
    prob = cp.Problem(cp.Minimize(cost), cons)
    times = []
    big = 1e6  # CVXPY parameters must be finite
    for xi, u_prev, ref, lo, hi in instances:
        F.value = Phi @ xi
        R.value = ref.reshape(-1)
        lo_p.value = np.clip(np.broadcast_to(lo, (n, 3)).reshape(-1), -big, big)
        hi_p.value = np.clip(np.broadcast_to(hi, (n, 3)).reshape(-1), -big, big)
        tl, th = T.bounds(u_prev)
        t_lo.value = np.maximum(tl, -1e6)
        t_hi.value = th
        t0 = time.perf_counter()
        prob.solve(
            solver=cp.OSQP, eps_abs=cfg.osqp_eps_abs, eps_rel=cfg.osqp_eps_rel, warm_start=True
        )
        times.append((time.perf_counter() - t0) * 1e6)
    a = np.asarray(times[5:])
    return {
        "p50": round(float(np.percentile(a, 50)), 1),
        "p99": round(float(np.percentile(a, 99)), 1),
    }


def time_cvxpy_rebuilt(
    cfg: MpcConfig, instances: list[tuple[np.ndarray, ...]], limit: int = 100
) -> dict[str, float]:
    """The same QP built afresh at every step from the step's numbers (no Parameters): how a
    first controller is usually written. Times the build (canonicalisation) and the solve."""
    mpc = FormationMpc(cfg)
    n, m = cfg.horizon_n, cfg.control_horizon_m
    G, Phi, T = mpc.G, mpc.Phi, mpc.thrust
    E = np.tile(np.eye(3), (n, 1))
    big = 1e6
    times = []
    for xi, u_prev, ref, lo, hi in instances[: limit + 5]:
        t0 = time.perf_counter()
        du = cp.Variable(3 * m)
        s = cp.Variable(3, nonneg=True)
        y = G @ du + Phi @ xi
        cost = cfg.eta * cp.sum_squares(y - ref.reshape(-1)) + cfg.rho * cp.sum_squares(du)
        cost += cfg.slack_weight_per_m * cp.sum(s) + 0.5 * cfg.slack_quad_weight * cp.sum_squares(s)
        tl, th = T.bounds(u_prev)
        cons = [
            y + E @ s >= np.clip(np.broadcast_to(lo, (n, 3)).reshape(-1), -big, big),
            y - E @ s <= np.clip(np.broadcast_to(hi, (n, 3)).reshape(-1), -big, big),
            T.A @ du <= th,
            T.A @ du >= np.maximum(tl, -big),
            cp.abs(du) <= cfg.delta_u_max_m_s2,
        ]
        cp.Problem(cp.Minimize(cost), cons).solve(
            solver=cp.OSQP, eps_abs=cfg.osqp_eps_abs, eps_rel=cfg.osqp_eps_rel
        )
        times.append((time.perf_counter() - t0) * 1e6)
    a = np.asarray(times[5:])
    return {
        "p50": round(float(np.percentile(a, 50)), 1),
        "p99": round(float(np.percentile(a, 99)), 1),
    }
