"""The incremental-input MPC (27)-(35): hard rows, soft rows, optimality, QP structure.

Backend-agnostic properties run on OSQP (the default) and on DAQP when it is installed.
"""

from __future__ import annotations

import importlib.util
import math
from typing import Any

import numpy as np
import osqp
import pytest
import scipy.sparse as sp
from hypothesis import given, settings
from hypothesis import strategies as st

from mavformation.core.mpc import FormationMpc, SolveStatus
from mavformation.core.params import MpcConfig

try:  # the OSQP status table moved to qp_backends with the solver choice
    from mavformation.core.qp_backends import _OSQP_STATUS
except ImportError:  # pragma: no cover - the core before qp_backends
    from mavformation.core.mpc import _STATUS as _OSQP_STATUS  # type: ignore[attr-defined,no-redef]

CFG = MpcConfig()  # the paper's settings (Sec IV) plus our |Delta u| <= 0.2 rows
# _cfg gives OSQP room to converge from a cold start: the guarantees on the rows are those of a
# converged solve (a cold solve of these problems takes 2700-5300 iterations; in the closed loop
# OSQP warm-starts and needs a handful).
N, M = CFG.horizon_n, CFG.control_horizon_m
G_E3 = np.array([0.0, 0.0, CFG.g_m_s2])
PHI_MAX = math.radians(CFG.phi_max_deg)
FZ_MAX = CFG.f_max_n * math.cos(PHI_MAX)
FREE_LO, FREE_HI = np.full(3, -np.inf), np.full(3, np.inf)
SOLVERS = ["osqp", "daqp"]


def _osqp(mpc: FormationMpc) -> Any:
    """The mpc's osqp.OSQP object (behind the backend interface, or directly on older cores)."""
    backend = getattr(mpc, "_backend", mpc)
    return backend._solver


def _cfg(solver: str, **kw: Any) -> MpcConfig:
    """MpcConfig with the chosen QP backend; OSQP is given room to converge from a cold start."""
    if solver != "osqp":
        if importlib.util.find_spec(solver) is None:
            pytest.skip(f"{solver} not installed")
        kw["solver"] = solver
    else:  # OSQP's own answer, not the rescue's (it would take over after rescue_after_iter)
        kw.setdefault("rescue_solver", "none")
    kw.setdefault("osqp_max_iter", 50_000)
    return MpcConfig(**kw)


def _row_tol(solver: str, status: SolveStatus, scale: float) -> float:
    """Allowed violation of a row whose values are of size `scale`.

    OSQP: its primal residual bound eps_abs + eps_rel max(|A z|, |z|), relaxed 10x for
    SOLVED_INACCURATE. DAQP (active set) meets the active rows to its primal tolerance, 1e-6."""
    if solver == "daqp":
        return 1e-6
    tol = CFG.osqp_eps_abs + CFG.osqp_eps_rel * scale
    return tol if status is SolveStatus.SOLVED else 10.0 * tol


def _xi(pos: np.ndarray, vel: np.ndarray, acc: np.ndarray | None = None) -> np.ndarray:
    """xi(k) of (23): at pos with velocity vel, having accelerated at acc over the last step."""
    acc = np.zeros(3) if acc is None else acc
    dx = np.column_stack([vel * CFG.ts_s, acc * CFG.ts_s]).ravel()  # [drx dvx dry dvy drz dvz]
    return np.concatenate([dx, pos])


def _future_thrust(u_prev: np.ndarray, delta_u: np.ndarray, mass: float = 1.0) -> np.ndarray:
    """f(k+t) = m (u(k-1) + sum_{s<=t} Delta u(k+s) + g e3), t = 0..M-1 (36)."""
    return mass * (u_prev + np.cumsum(delta_u.reshape(-1, 3), axis=0) + G_E3)


def _reference_qp(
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


def _cost(mpc: FormationMpc, xi: np.ndarray, ref: np.ndarray, du: np.ndarray) -> float:
    """J of (35) with Q = eta I, R = rho I."""
    e = mpc.G @ du + mpc.Phi @ xi - ref.reshape(-1)
    return float(mpc.cfg.eta * e @ e + mpc.cfg.rho * du @ du)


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
    mpc = FormationMpc(_cfg(solver))
    pos = rng.uniform([-20.0, -20.0, 1.0], [20.0, 20.0, 20.0])
    xi = _xi(pos, rng.normal(scale=0.5, size=3), rng.normal(scale=0.5, size=3))
    ref = np.tile(pos + rng.normal(scale=1.0, size=3), (N, 1))  # up to metres: rows go active
    r = tilt_frac * fz * math.tan(PHI_MAX) * math.cos(math.pi / CFG.pyramid_faces)
    u_prev = np.array([r * math.cos(az), r * math.sin(az), fz]) / CFG.mass_kg - G_E3
    step = mpc.solve(xi, u_prev, ref, FREE_LO, FREE_HI)
    assert step.status.usable
    # The rows' values are at most ~ |G dU| ~ a few m and |fz| here (see _row_tol).
    scale = max(1.0, float(np.max(np.abs(mpc.G @ step.delta_u))), fz)
    tol = _row_tol(solver, step.status, scale)
    f = _future_thrust(u_prev, step.delta_u, CFG.mass_kg)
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
    mpc = FormationMpc(_cfg(solver))
    pos = np.array([0.0, 0.0, 2.0])
    xi = _xi(pos, np.zeros(3))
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
    du_ref = _reference_qp(mpc, xi, np.zeros(3), ref, FREE_LO, hi)
    j, j_ref = _cost(mpc, xi, ref, step.delta_u), _cost(mpc, xi, ref, du_ref)
    # Cost within 1e-3 relative (measured 1e-8), first increment within 1e-2 m/s^2 (measured
    # 8e-5: the cost is flat along some directions of dU, so dU is looser than J).
    assert j == pytest.approx(j_ref, rel=1e-3)
    np.testing.assert_allclose(step.delta_u[:3], du_ref[:3], atol=1e-2)


@pytest.mark.parametrize("solver", SOLVERS)
def test_infeasible_bounds_still_give_a_command(solver: str) -> None:
    """Two neighbours squeezing: y >= 0.5 (from the one at y = -0.5) and y <= -0.5 (the one at
    y = 0.5), D = [0 1 0]. No hard problem exists; the soft one still answers."""
    # the agent's own settings (osqp_max_iter = 1000): the answer must come within them
    mpc = FormationMpc(_cfg(solver, osqp_max_iter=CFG.osqp_max_iter))
    xi = _xi(np.array([0.0, 0.0, 2.0]), np.zeros(3))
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
    cfg = _cfg(
        solver, delta_u_max_m_s2=0.0, osqp_eps_abs=1e-9, osqp_eps_rel=1e-9, osqp_max_iter=200_000
    )
    mpc = FormationMpc(cfg)
    rng = np.random.default_rng(5)
    G, Phi = mpc.G, mpc.Phi
    H = cfg.eta * G.T @ G + cfg.rho * np.eye(3 * M)
    for _ in range(5):
        pos = rng.uniform([-5.0, -5.0, 1.0], [5.0, 5.0, 10.0])
        xi = _xi(pos, rng.normal(scale=0.05, size=3))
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
        xi = _xi(pos, rng.normal(scale=0.05, size=3))
        ref = np.tile(pos + rng.normal(scale=0.01, size=3), (N, 1))
        step = mpc.solve(xi, np.zeros(3), ref, FREE_LO, FREE_HI)
        assert step.status.usable
        G, F = mpc.G, mpc.Phi @ xi
        du_ls = np.linalg.solve(
            cfg.eta * G.T @ G + cfg.rho * np.eye(3 * M), cfg.eta * G.T @ (ref.reshape(-1) - F)
        )
        assert _cost(mpc, xi, ref, step.delta_u) == pytest.approx(
            _cost(mpc, xi, ref, du_ls), rel=1e-4
        )


def test_cold_unconstrained_solve_is_near_the_least_squares_solution() -> None:
    cfg = MpcConfig(delta_u_max_m_s2=0.0)
    mpc = FormationMpc(cfg)
    pos = np.array([0.0, 0.0, 2.0])
    xi = _xi(pos, np.zeros(3))
    ref = np.tile(pos + np.array([0.00126, -0.00132, 0.0064]), (N, 1))
    step = mpc.solve(xi, np.zeros(3), ref, FREE_LO, FREE_HI)
    G, F = mpc.G, mpc.Phi @ xi
    du_ls = np.linalg.solve(
        cfg.eta * G.T @ G + cfg.rho * np.eye(3 * M), cfg.eta * G.T @ (ref.reshape(-1) - F)
    )
    # a loose 5 %: this is about a gross miss, not about the 1e-4 stopping rule
    assert np.linalg.norm(step.delta_u - du_ls) <= 0.05 * np.linalg.norm(du_ls)


# ------------------------------------------------------------------------------ QP structure


def test_qp_size_is_independent_of_the_number_of_neighbours() -> None:
    from mavformation.core.constraints import ActiveCollision, collision_bounds

    mpc = FormationMpc(CFG)
    # z = [Delta U (3M); s (3)]; rows: outputs lower/upper (3N each), thrust M (faces + 1),
    # slack >= 0 (3), |Delta u| (3M)
    assert mpc.n_variables == 3 * M + 3
    assert mpc.n_rows == 6 * N + M * (CFG.pyramid_faces + 1) + 3 + 3 * M
    A0 = mpc._A.copy()
    own = np.array([0.0, 0.0, 2.0])
    xi = _xi(own, np.zeros(3))
    ref = np.tile(own, (N, 1))
    rng = np.random.default_rng(3)
    for n_nb in (0, 1, 2, 7, 30):
        nbs = [
            ActiveCollision(
                i + 1, own + rng.uniform(-5, 5, 3) + np.array([0, 0, 10]), np.array([0, 1.0, 0])
            )
            for i in range(n_nb)
        ]
        lo, hi = collision_bounds(own, nbs)
        assert lo.shape == hi.shape == (3,)
        mpc.solve(xi, np.zeros(3), ref, lo, hi)
        assert mpc.n_variables == 3 * M + 3
        assert mpc.n_rows == 6 * N + M * (CFG.pyramid_faces + 1) + 3 + 3 * M
        assert (mpc._A != A0).nnz == 0


def test_only_q_l_u_change_over_200_solves(monkeypatch: pytest.MonkeyPatch) -> None:
    mpc = FormationMpc(CFG)
    keys: set[str] = set()
    matrix_updates: list[str] = []
    ext = _osqp(mpc)._solver  # the extension's solver: the backend updates it directly

    class Spy:
        """The extension's solver, recording which data each update changes."""

        def update_data_vec(self, **kwargs: np.ndarray) -> None:
            keys.update(k for k, v in kwargs.items() if v is not None)
            ext.update_data_vec(**kwargs)

        def update_data_mat(self, **kwargs: np.ndarray) -> None:
            matrix_updates.append(",".join(kwargs))

        def __getattr__(self, name: str) -> object:
            return getattr(ext, name)

    monkeypatch.setattr(_osqp(mpc), "_solver", Spy())
    frozen = {
        name: np.array(getattr(mpc, name), copy=True)
        for name in ("G", "Phi", "_W", "_Gt2eta", "_GtPhi2eta", "_GtG2")
    }
    A0 = mpc._A.copy()
    cache = _osqp(mpc)._derivative_cache  # osqp's own copy of the problem data
    P0, Acache0 = cache["P"].copy(), cache["A"].copy()
    rng = np.random.default_rng(11)
    pos = np.array([0.0, 0.0, 2.0])
    u_prev = np.zeros(3)
    for k in range(200):
        xi = _xi(pos + rng.normal(scale=0.1, size=3), rng.normal(scale=0.2, size=3))
        ref = np.tile(pos + rng.normal(scale=0.3, size=3), (N, 1))
        lo = np.where(rng.random(3) < 0.3, -1.0, -np.inf)
        hi = np.where(rng.random(3) < 0.3, 5.0, np.inf)
        step = mpc.solve(xi, u_prev, ref, lo, hi)
        if k % 2:
            u_prev = step.u_enu_m_s2
    assert keys == {"q", "l", "u"} and not matrix_updates  # never Px / Ax
    for name, arr in frozen.items():
        np.testing.assert_array_equal(getattr(mpc, name), arr, err_msg=name)
    assert (mpc._A != A0).nnz == 0
    cache = _osqp(mpc)._derivative_cache
    assert (cache["P"] != P0).nnz == 0 and (cache["A"] != Acache0).nnz == 0


# ------------------------------------------------------------------------------ statuses


def test_solve_status_mapping_matches_osqp() -> None:
    S = osqp.SolverStatus
    expected = {
        S.OSQP_SOLVED: SolveStatus.SOLVED,
        S.OSQP_SOLVED_INACCURATE: SolveStatus.INACCURATE,
        S.OSQP_PRIMAL_INFEASIBLE: SolveStatus.INFEASIBLE,
        S.OSQP_PRIMAL_INFEASIBLE_INACCURATE: SolveStatus.INFEASIBLE,
        S.OSQP_DUAL_INFEASIBLE: SolveStatus.FAILED,
        S.OSQP_DUAL_INFEASIBLE_INACCURATE: SolveStatus.FAILED,
        S.OSQP_MAX_ITER_REACHED: SolveStatus.MAX_ITER,
        S.OSQP_TIME_LIMIT_REACHED: SolveStatus.TIME_LIMIT,
    }
    for osqp_status, ours in expected.items():
        assert _OSQP_STATUS.get(int(osqp_status), SolveStatus.FAILED) is ours, osqp_status
    # anything else (non-convex, SIGINT, unsolved) is a failure, via the default of solve()
    for other in (S.OSQP_NON_CVX, S.OSQP_SIGINT, S.OSQP_UNSOLVED):
        assert _OSQP_STATUS.get(int(other), SolveStatus.FAILED) is SolveStatus.FAILED
    usable = {s for s in SolveStatus if s.usable}
    assert usable == {SolveStatus.SOLVED, SolveStatus.INACCURATE}


def test_max_iter_status_end_to_end() -> None:
    mpc = FormationMpc(MpcConfig(osqp_max_iter=1, rescue_solver="none"))
    xi = _xi(np.array([0.0, 0.0, 2.0]), np.zeros(3))
    step = mpc.solve(xi, np.zeros(3), np.tile([1.0, 1.0, 3.0], (N, 1)), FREE_LO, FREE_HI)
    assert step.status is SolveStatus.MAX_ITER and step.iterations == 1
    assert np.all(np.isfinite(step.delta_u))


def test_with_a_rescue_osqp_hands_over_after_rescue_after_iter() -> None:
    """OSQP stops at rescue_after_iter (not osqp_max_iter) and DAQP's exact solution is flown."""
    xi = _xi(np.array([0.0, 0.0, 2.0]), np.zeros(3))
    ref = np.tile([1.0, 1.0, 3.0], (N, 1))
    capped = FormationMpc(MpcConfig(rescue_after_iter=1, osqp_max_iter=1000))
    step = capped.solve(xi, np.zeros(3), ref, FREE_LO, FREE_HI)
    exact = FormationMpc(MpcConfig(solver="daqp")).solve(xi, np.zeros(3), ref, FREE_LO, FREE_HI)
    assert step.rescued and step.status is SolveStatus.SOLVED
    assert step.iterations == 1 + exact.iterations  # OSQP's one, then DAQP's
    np.testing.assert_allclose(step.delta_u, exact.delta_u, atol=1e-9)
