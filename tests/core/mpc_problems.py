"""Problems and independent answers for the MPC's tests (tests/core/test_mpc*.py): the paper's
settings, the state xi(k) of (23), the future thrust of (36), the cost J of (35), and Problem 2
solved again with hard output rows by OSQP at 1e-10."""

from __future__ import annotations

import importlib.util
import math
from typing import Any

import numpy as np
import osqp
import pytest
import scipy.sparse as sp

from mavformation.core.mpc import FormationMpc, SolveStatus
from mavformation.core.params import MpcConfig

CFG = MpcConfig()  # the paper's settings (Sec IV) plus our |Delta u| <= 0.2 rows
# cfg_for gives OSQP room to converge from a cold start: the guarantees on the rows are those of a
# converged solve (a cold solve of these problems takes 2700-5300 iterations; in the closed loop
# OSQP warm-starts and needs a handful).
N, M = CFG.horizon_n, CFG.control_horizon_m
G_E3 = np.array([0.0, 0.0, CFG.g_m_s2])
PHI_MAX = math.radians(CFG.phi_max_deg)
FZ_MAX = CFG.f_max_n * math.cos(PHI_MAX)
FREE_LO, FREE_HI = np.full(3, -np.inf), np.full(3, np.inf)
SOLVERS = ["osqp", "daqp"]


def osqp_of(mpc: FormationMpc) -> Any:
    """The mpc's osqp.OSQP object (behind the backend interface, or directly on older cores)."""
    backend = getattr(mpc, "_backend", mpc)
    return backend._solver


def cfg_for(solver: str, **kw: Any) -> MpcConfig:
    """MpcConfig with the chosen QP backend; OSQP is given room to converge from a cold start."""
    if solver != "osqp":
        if importlib.util.find_spec(solver) is None:
            pytest.skip(f"{solver} not installed")
        kw["solver"] = solver
    else:  # OSQP's own answer, not the rescue's (it would take over after rescue_after_iter)
        kw.setdefault("rescue_solver", "none")
    kw.setdefault("osqp_max_iter", 50_000)
    return MpcConfig(**kw)


def row_tol(solver: str, status: SolveStatus, scale: float) -> float:
    """Allowed violation of a row whose values are of size `scale`.

    OSQP: its primal residual bound eps_abs + eps_rel max(|A z|, |z|), relaxed 10x for
    SOLVED_INACCURATE. DAQP (active set) meets the active rows to its primal tolerance, 1e-6."""
    if solver == "daqp":
        return 1e-6
    tol = CFG.osqp_eps_abs + CFG.osqp_eps_rel * scale
    return tol if status is SolveStatus.SOLVED else 10.0 * tol


def xi_of(pos: np.ndarray, vel: np.ndarray, acc: np.ndarray | None = None) -> np.ndarray:
    """xi(k) of (23): at pos with velocity vel, having accelerated at acc over the last step."""
    acc = np.zeros(3) if acc is None else acc
    dx = np.column_stack([vel * CFG.ts_s, acc * CFG.ts_s]).ravel()  # [drx dvx dry dvy drz dvz]
    return np.concatenate([dx, pos])


def future_thrust(u_prev: np.ndarray, delta_u: np.ndarray, mass: float = 1.0) -> np.ndarray:
    """f(k+t) = m (u(k-1) + sum_{s<=t} Delta u(k+s) + g e3), t = 0..M-1 (36)."""
    return mass * (u_prev + np.cumsum(delta_u.reshape(-1, 3), axis=0) + G_E3)


def reference_qp(
    mpc: FormationMpc,
    xi: np.ndarray,
    u_prev: np.ndarray,
    ref: np.ndarray,
    lo3: np.ndarray,
    hi3: np.ndarray,
) -> np.ndarray:
    """An independent solve of Problem 2 with HARD output rows: no slack, no whitening, built from
    G and F directly, OSQP run to 1e-10 with polishing."""
    cfg = mpc.cfg
    n, m = cfg.horizon_n, cfg.control_horizon_m
    G, F = mpc.G, mpc.Phi @ xi
    P = 2.0 * (cfg.eta * G.T @ G + cfg.rho * np.eye(3 * m))
    q = 2.0 * cfg.eta * G.T @ (F - ref.reshape(-1))
    lo = np.maximum(np.tile(cfg.r_min_enu_m, n), np.tile(lo3, n)) - F
    hi = np.minimum(np.tile(cfg.r_max_enu_m, n), np.tile(hi3, n)) - F
    t_lo, t_hi = mpc.thrust.bounds(u_prev)
    du_max = cfg.delta_u_max_m_s2 if cfg.delta_u_max_m_s2 > 0 else np.inf
    A = np.vstack([G, mpc.thrust.A, np.eye(3 * m)])
    lb = np.concatenate([lo, t_lo, np.full(3 * m, -du_max)])
    ub = np.concatenate([hi, t_hi, np.full(3 * m, du_max)])
    s = osqp.OSQP()
    s.setup(
        sp.csc_matrix(P),
        q,
        sp.csc_matrix(A),
        lb,
        ub,
        verbose=False,
        eps_abs=1e-10,
        eps_rel=1e-10,
        max_iter=200_000,
        polishing=True,
    )
    res = s.solve(raise_error=False)
    assert res.info.status_val == osqp.SolverStatus.OSQP_SOLVED
    return np.asarray(res.x)


def qp_cost(mpc: FormationMpc, xi: np.ndarray, ref: np.ndarray, du: np.ndarray) -> float:
    """J of (35) with Q = eta I, R = rho I."""
    e = mpc.G @ du + mpc.Phi @ xi - ref.reshape(-1)
    return float(mpc.cfg.eta * e @ e + mpc.cfg.rho * du @ du)
