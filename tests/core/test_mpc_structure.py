"""The incremental-input MPC's QP: its size and data fixed over solves (only q, l, u change),
the solver statuses, OSQP's rescue and the exact shortcut when no row binds."""

from __future__ import annotations

import numpy as np
import osqp
import pytest

from mavformation.core.mpc import FormationMpc, SolveStatus
from mavformation.core.params import MpcConfig
from mavformation.core.qp_backends import _OSQP_STATUS
from tests.core.mpc_problems import (
    CFG,
    FREE_HI,
    FREE_LO,
    M,
    N,
    osqp_of,
    xi_of,
)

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
    xi = xi_of(own, np.zeros(3))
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
    ext = osqp_of(mpc)._solver  # the extension's solver: the backend updates it directly

    class Spy:
        """The extension's solver, recording which data each update changes."""

        def update_data_vec(self, **kwargs: np.ndarray) -> None:
            keys.update(k for k, v in kwargs.items() if v is not None)
            ext.update_data_vec(**kwargs)

        def update_data_mat(self, **kwargs: np.ndarray) -> None:
            matrix_updates.append(",".join(kwargs))

        def __getattr__(self, name: str) -> object:
            return getattr(ext, name)

    monkeypatch.setattr(osqp_of(mpc), "_solver", Spy())
    frozen = {
        name: np.array(getattr(mpc, name), copy=True)
        for name in ("G", "Phi", "_W", "_Gt2eta", "_GtPhi2eta", "_GtG2")
    }
    A0 = mpc._A.copy()
    cache = osqp_of(mpc)._derivative_cache  # osqp's own copy of the problem data
    P0, Acache0 = cache["P"].copy(), cache["A"].copy()
    rng = np.random.default_rng(11)
    pos = np.array([0.0, 0.0, 2.0])
    u_prev = np.zeros(3)
    for k in range(200):
        xi = xi_of(pos + rng.normal(scale=0.1, size=3), rng.normal(scale=0.2, size=3))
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
    cache = osqp_of(mpc)._derivative_cache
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
    xi = xi_of(np.array([0.0, 0.0, 2.0]), np.zeros(3))
    step = mpc.solve(xi, np.zeros(3), np.tile([1.0, 1.0, 3.0], (N, 1)), FREE_LO, FREE_HI)
    assert step.status is SolveStatus.MAX_ITER and step.iterations == 1
    assert np.all(np.isfinite(step.delta_u))


def test_with_a_rescue_osqp_hands_over_after_rescue_after_iter() -> None:
    """OSQP stops at rescue_after_iter (not osqp_max_iter) and DAQP's exact solution is flown."""
    xi = xi_of(np.array([0.0, 0.0, 2.0]), np.zeros(3))
    ref = np.tile([1.0, 1.0, 3.0], (N, 1))
    capped = FormationMpc(MpcConfig(rescue_after_iter=1, osqp_max_iter=1000))
    step = capped.solve(xi, np.zeros(3), ref, FREE_LO, FREE_HI)
    exact = FormationMpc(MpcConfig(solver="daqp")).solve(xi, np.zeros(3), ref, FREE_LO, FREE_HI)
    assert step.rescued and step.status is SolveStatus.SOLVED
    assert step.iterations == 1 + exact.iterations  # OSQP's one, then DAQP's
    np.testing.assert_allclose(step.delta_u, exact.delta_u, atol=1e-9)


def test_no_binding_row_is_solved_without_osqp_exactly() -> None:
    """A small offset from the reference: no row binds, so the unconstrained optimum w = -q
    (whitened, slacks 0) is the solution: 0 OSQP iterations, and DAQP's exact answer."""
    xi = xi_of(np.array([0.0, 0.001, 2.0]), np.zeros(3))  # Delta u ~0.01, inside the 0.2 bound
    ref = np.tile([0.0, 0.0, 2.0], (N, 1))
    step = FormationMpc(CFG).solve(xi, np.zeros(3), ref, FREE_LO, FREE_HI)
    exact = FormationMpc(MpcConfig(solver="daqp")).solve(xi, np.zeros(3), ref, FREE_LO, FREE_HI)
    assert step.iterations == 0 and step.status is SolveStatus.SOLVED and not step.rescued
    np.testing.assert_allclose(step.delta_u, exact.delta_u, atol=1e-9)


def test_a_binding_row_still_goes_to_the_solver() -> None:
    """A 1 m step wants more than the 10 deg cone: the unconstrained point breaks a thrust row,
    so OSQP (or its rescue) solves, and the answer keeps the rows."""
    xi = xi_of(np.array([0.0, 0.0, 2.0]), np.zeros(3))
    ref = np.tile([1.0, 1.0, 3.0], (N, 1))
    step = FormationMpc(CFG).solve(xi, np.zeros(3), ref, FREE_LO, FREE_HI)
    assert step.iterations > 0 and step.hard_violation_n <= 1e-2
