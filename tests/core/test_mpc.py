"""The incremental-input MPC (27)-(35): hard rows, soft rows, optimality (problems and their
independent answers: tests/core/mpc_problems.py; the QP's structure and statuses:
tests/core/test_mpc_structure.py).

Backend-agnostic properties run on OSQP (the default) and on DAQP when it is installed.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from mavformation.core.mpc import FormationMpc, SolveStatus
from mavformation.core.params import MpcConfig
from tests.core.mpc_problems import (
    CFG,
    FREE_HI,
    FREE_LO,
    FZ_MAX,
    G_E3,
    PHI_MAX,
    SOLVERS,
    M,
    N,
    cfg_for,
    future_thrust,
    qp_cost,
    reference_qp,
    row_tol,
    xi_of,
)

# ------------------------------------------------------------------------------ hard rows


@pytest.mark.parametrize("solver", SOLVERS)
@settings(max_examples=30, deadline=None)
@given(
    seed=st.integers(0, 2**32 - 1),
    fz=st.floats(2.5, 19.5),
    tilt_frac=st.floats(0.0, 0.95),
    az=st.floats(-math.pi, math.pi),
)
def test_solution_satisfies_every_hard_row(
    solver: str, seed: int, fz: float, tilt_frac: float, az: float
) -> None:
    """Random feasible problems (u(k-1) inside the pyramid, so Delta U = 0 is feasible)."""
    rng = np.random.default_rng(seed)
    mpc = FormationMpc(cfg_for(solver))
    pos = rng.uniform([-20.0, -20.0, 1.0], [20.0, 20.0, 20.0])
    xi = xi_of(pos, rng.normal(scale=0.5, size=3), rng.normal(scale=0.5, size=3))
    ref = np.tile(pos + rng.normal(scale=1.0, size=3), (N, 1))  # up to metres: rows go active
    r = tilt_frac * fz * math.tan(PHI_MAX) * math.cos(math.pi / CFG.pyramid_faces)
    u_prev = np.array([r * math.cos(az), r * math.sin(az), fz]) / CFG.mass_kg - G_E3
    step = mpc.solve(xi, u_prev, ref, FREE_LO, FREE_HI)
    assert step.status.usable
    # The rows' values are at most ~ |G dU| ~ a few m and |fz| here (see row_tol).
    scale = max(1.0, float(np.max(np.abs(mpc.G @ step.delta_u))), fz)
    tol = row_tol(solver, step.status, scale)
    f = future_thrust(u_prev, step.delta_u, CFG.mass_kg)
    assert np.max(f @ mpc.thrust.faces.T) <= tol  # pyramid (measured <= 1e-9 N OSQP, 2e-13 DAQP)
    assert np.min(f[:, 2]) >= CFG.f_min_n - tol
    assert np.max(f[:, 2]) <= FZ_MAX + tol
    # |Delta u| <= delta_u_max (measured <= 5e-5 m/s^2 over the limit with OSQP, 2e-12 DAQP)
    assert np.max(np.abs(step.delta_u)) <= CFG.delta_u_max_m_s2 + tol
    # ... hence the true cone and magnitude limits hold too
    # The pyramid's vertices lie on the cone, so a vertex solution exceeds phi_max by the row
    # tolerance over fz: tol / fz rad (1e-6 rad floor).
    tilt = np.arctan2(np.hypot(f[:, 0], f[:, 1]), f[:, 2])
    assert np.max(tilt) <= PHI_MAX + max(1e-6, tol / float(np.min(f[:, 2])))
    assert np.all(np.linalg.norm(f, axis=1) <= CFG.f_max_n + tol)
    assert step.hard_violation_n <= tol
    # the applied input is u*(k) = u*(k-1) + Delta u*(k) (first block)
    np.testing.assert_array_equal(step.u_enu_m_s2, u_prev + step.delta_u[:3])
    np.testing.assert_allclose(
        step.predicted_y_enu_m.ravel(), mpc.G @ step.delta_u + mpc.Phi @ xi, atol=1e-12
    )


# ------------------------------------------------------------------------------ soft rows


@pytest.mark.parametrize("solver", SOLVERS)
def test_feasible_collision_bound_is_met_exactly_by_the_penalty(solver: str) -> None:
    """Exactness of the L-inf penalty: when the hard problem is feasible, the soft optimum is the
    hard one (slack ~ 0). The vehicle at rest at y = 0 wants y = 2 but a bound y <= 0.5 sits
    between (neighbour at y = 1.5 with d_y = 1)."""
    mpc = FormationMpc(cfg_for(solver))
    pos = np.array([0.0, 0.0, 2.0])
    xi = xi_of(pos, np.zeros(3))
    ref = np.tile([0.0, 2.0, 2.0], (N, 1))
    hi = np.array([np.inf, 0.5, np.inf])
    step = mpc.solve(xi, np.zeros(3), ref, FREE_LO, hi)
    assert step.status.usable
    y = step.predicted_y_enu_m[:, 1]
    # The bound is active (the prediction rides it) and is kept to OSQP's tolerance, not to a
    # penalty trade-off: 1e-3 m is ten times eps_abs (measured 0).
    assert np.max(y) > 0.5 - 0.05
    assert step.max_violation_m <= 1e-3
    assert np.max(y) <= 0.5 + 1e-3
    # The same optimum as the hard-constrained problem solved independently.
    du_ref = reference_qp(mpc, xi, np.zeros(3), ref, FREE_LO, hi)
    j, j_ref = qp_cost(mpc, xi, ref, step.delta_u), qp_cost(mpc, xi, ref, du_ref)
    # Cost within 1e-3 relative (measured 1e-8), first increment within 1e-2 m/s^2 (measured
    # 8e-5: the cost is flat along some directions of dU, so dU is looser than J).
    assert j == pytest.approx(j_ref, rel=1e-3)
    np.testing.assert_allclose(step.delta_u[:3], du_ref[:3], atol=1e-2)


@pytest.mark.parametrize("solver", SOLVERS)
def test_infeasible_bounds_still_give_a_command(solver: str) -> None:
    """Two neighbours squeezing: y >= 0.5 (from the one at y = -0.5) and y <= -0.5 (the one at
    y = 0.5), D = [0 1 0]. No hard problem exists; the soft one still answers."""
    # the agent's own settings (osqp_max_iter = 1000): the answer must come within them
    mpc = FormationMpc(cfg_for(solver, osqp_max_iter=CFG.osqp_max_iter))
    xi = xi_of(np.array([0.0, 0.0, 2.0]), np.zeros(3))
    ref = np.tile([0.0, 0.0, 2.0], (N, 1))
    lo = np.array([-np.inf, 0.5, -np.inf])
    hi = np.array([np.inf, -0.5, np.inf])
    for _ in range(3):
        step = mpc.solve(xi, np.zeros(3), ref, lo, hi)
        assert step.status.usable or step.status is SolveStatus.MAX_ITER
        assert np.all(np.isfinite(step.delta_u)) and np.all(np.isfinite(step.u_enu_m_s2))
        # one slack per axis serves both sides: the least L-inf violation is half the gap, 0.5 m
        assert step.max_violation_m > 0.4  # measured 0.5
        assert step.hard_violation_n <= 1e-2


# ------------------------------------------------------------------------------ optimality


@pytest.mark.parametrize("solver", SOLVERS)
def test_unconstrained_solution_is_the_least_squares_solution_of_35(solver: str) -> None:
    """All bounds infinite, delta_u_max = 0 (the paper's literal problem), small reference offset:
    no row is active and Delta U solves (G'QG + R) dU = G'Q (R_d - F).

    OSQP is run to 1e-9 here: the test checks that the QP is (35) (assembly of q, the whitening),
    not OSQP's default 1e-4 stopping rule, which on this ill-conditioned Hessian (eigenvalues from
    2 rho to ~1e4) leaves up to ~3e-3 relative error in dU even when SOLVED.
    """
    cfg = cfg_for(
        solver, delta_u_max_m_s2=0.0, osqp_eps_abs=1e-9, osqp_eps_rel=1e-9, osqp_max_iter=200_000
    )
    mpc = FormationMpc(cfg)
    rng = np.random.default_rng(5)
    G, Phi = mpc.G, mpc.Phi
    H = cfg.eta * G.T @ G + cfg.rho * np.eye(3 * M)
    for _ in range(5):
        pos = rng.uniform([-5.0, -5.0, 1.0], [5.0, 5.0, 10.0])
        xi = xi_of(pos, rng.normal(scale=0.05, size=3))
        ref = np.tile(pos + rng.normal(scale=0.01, size=3), (N, 1))
        step = mpc.solve(xi, np.zeros(3), ref, FREE_LO, FREE_HI)
        assert step.status is SolveStatus.SOLVED
        du_ls = np.linalg.solve(H, cfg.eta * G.T @ (ref.reshape(-1) - Phi @ xi))
        # precondition: the thrust rows are inactive at the least-squares solution
        t_lo, t_hi = mpc.thrust.bounds(np.zeros(3))
        rows = mpc.thrust.A @ du_ls
        assert np.min(t_hi - rows) > 0.1 and np.min(rows - t_lo) > 0.1
        # 1e-3 relative as required (measured <= 7e-6 OSQP, 3e-13 DAQP)
        rel = np.linalg.norm(step.delta_u - du_ls) / np.linalg.norm(du_ls)
        assert rel <= 1e-3


def test_unconstrained_solution_at_the_default_stopping_rule() -> None:
    """The same problem at the default tolerances (eps 1e-4), given the iterations to converge:
    the cost is optimal to 1e-4 relative once OSQP reports a usable status (measured <= 7e-6;
    dU itself is off by up to 3e-3 relative, along the cost's flat directions)."""
    cfg = MpcConfig(delta_u_max_m_s2=0.0, osqp_max_iter=50_000)
    rng = np.random.default_rng(5)
    for _ in range(3):
        mpc = FormationMpc(cfg)
        pos = rng.uniform([-5.0, -5.0, 1.0], [5.0, 5.0, 10.0])
        xi = xi_of(pos, rng.normal(scale=0.05, size=3))
        ref = np.tile(pos + rng.normal(scale=0.01, size=3), (N, 1))
        step = mpc.solve(xi, np.zeros(3), ref, FREE_LO, FREE_HI)
        assert step.status.usable
        G, F = mpc.G, mpc.Phi @ xi
        du_ls = np.linalg.solve(
            cfg.eta * G.T @ G + cfg.rho * np.eye(3 * M), cfg.eta * G.T @ (ref.reshape(-1) - F)
        )
        assert qp_cost(mpc, xi, ref, step.delta_u) == pytest.approx(
            qp_cost(mpc, xi, ref, du_ls), rel=1e-4
        )


def test_cold_unconstrained_solve_is_near_the_least_squares_solution() -> None:
    cfg = MpcConfig(delta_u_max_m_s2=0.0)
    mpc = FormationMpc(cfg)
    pos = np.array([0.0, 0.0, 2.0])
    xi = xi_of(pos, np.zeros(3))
    ref = np.tile(pos + np.array([0.00126, -0.00132, 0.0064]), (N, 1))
    step = mpc.solve(xi, np.zeros(3), ref, FREE_LO, FREE_HI)
    G, F = mpc.G, mpc.Phi @ xi
    du_ls = np.linalg.solve(
        cfg.eta * G.T @ G + cfg.rho * np.eye(3 * M), cfg.eta * G.T @ (ref.reshape(-1) - F)
    )
    # a loose 5 %: this is about a gross miss, not about the 1e-4 stopping rule
    assert np.linalg.norm(step.delta_u - du_ls) <= 0.05 * np.linalg.norm(du_ls)
