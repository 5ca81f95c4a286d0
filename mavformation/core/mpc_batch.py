"""One control step of B controllers of one QP shape (core.mpc) as arrays over the vehicles.

The per-step arithmetic of (29), (32)-(35) and Problem 1's rows is written once, for a stack of
B vehicles (B = 1: ``FormationMpc.solve``; the offline runner: every vehicle of the swarm). Each
matrix-vector product is ``np.matmul(M, X[:, :, None])``: numpy then calls the same BLAS gemv per
vehicle as ``M @ x`` does, so a vehicle's bits do not depend on the batch it is solved in
(tests/core/test_mpc_batch.py); element-wise operations and max/min are exact either way. The QP
solves stay per vehicle (each vehicle's own OSQP workspace, warm-started from its own last
solution); the unconstrained optimum is taken without a solver where no row binds.
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import NDArray

from mavformation.core.qp_backends import DaqpBackend, OsqpBackend, QpResult, SolveStatus
from mavformation.core.separation import SeparationRows

if TYPE_CHECKING:
    from mavformation.core.mpc import FormationMpc

F64 = NDArray[np.float64]


@dataclass(frozen=True)
class MpcStep:
    """One solve. u is u*(k) = u*(k-1) + Delta u*(k) (m/s^2, ENU)."""

    u_enu_m_s2: F64
    delta_u: F64  # (3M,) Delta U*
    status: SolveStatus
    iterations: int
    solve_time_us: float  # the solver's own timer (the feasibility check's, without a solver)
    max_violation_m: float  # largest predicted violation of the soft rows, m
    rescued: bool  # OSQP stopped early and the rescue solver's exact solution is used
    hard_violation_n: float  # largest violation of the thrust rows by this Delta U, N
    delta_u_violation_m_s2: float  # largest excess of |Delta u| over delta_u_max (0 when off)
    predicted_y_enu_m: F64  # (N, 3) Y_N of (27)
    delta_u_finite: bool = True  # every entry of Delta U is finite


def _mv(M: F64, X: F64) -> F64:
    """(B, rows): M @ X[b] for every b, by the same gemv per vehicle as ``M @ x``."""
    if X.shape[0] == 1:  # one vehicle: M @ x itself (fewer views than the stacked product)
        one: F64 = np.dot(M, X[0]).reshape(1, -1)
        return one
    out: F64 = np.matmul(M, X[:, :, None])[:, :, 0]
    return out


def _keeps_rows(A: F64, z: F64, l: F64, u: F64) -> bool:
    """Whether z keeps every row, l <= A z <= u.

    A z = [w; s = 0] with w = -q_w (the whitened cost's optimum over w, slacks at their bound)
    that keeps every row is the QP's solution. DAQP, started cold from x = -H^-1 q (H block
    diagonal, I on w), then adds only the slacks' bounds s >= 0 (their rows are the most
    violated: a soft row holds s at the same negative value and is kept at z), rows without a
    w column: its w is -q_w bit for bit, as measured on every such step of sweep flights
    (tests/core/test_mpc_halfspace_free.py). Only its iteration count and time are not kept."""
    az = np.dot(A, z)
    return not (bool(np.less(az, l).any()) or bool(np.greater(az, u).any()))


class MpcBatch:
    """The controllers ``mpcs`` (one config) stepped together.

    Their QPs share the paper's rows and variables (the config's); half-space vehicles add a
    block of their own size after them (core.separation_qp), so the rows of q, l, u are as long
    as the largest QP's, and each vehicle's solver is given its own prefix of them."""

    def __init__(self, mpcs: Sequence[FormationMpc]) -> None:
        if not mpcs:
            raise ValueError("MpcBatch: no controllers")
        first = mpcs[0]
        for m in mpcs:
            if m.qp is not first.qp:
                raise ValueError("MpcBatch: controllers of one config only")
            if (m.separation_block is None) != (first.separation_block is None):
                raise ValueError("MpcBatch: controllers with a half-space block, or none")
        self.mpcs = tuple(mpcs)
        cfg, qp = first.cfg, first.qp
        b, n, m_ = len(mpcs), cfg.horizon_n, cfg.control_horizon_m
        self._b, self._n, self._nu, self._ns = b, n, 3 * m_, qp.n_slack
        self._nt = qp.thrust.A.shape[0]
        self._cfg, self._qp = cfg, qp
        # q, l, u of every vehicle, one row each (the constant rows as FormationMpc set them up),
        # a shorter QP's padded (l = -inf, u = inf, q = 0 beyond its own size).
        n_var, n_row = max(mp.n_variables for mp in mpcs), max(mp.n_rows for mp in mpcs)
        self._sizes = [(mp.n_variables, mp.n_rows) for mp in mpcs]
        self._q = np.zeros((b, n_var))
        self._l = np.full((b, n_row), -np.inf)
        self._u = np.full((b, n_row), np.inf)
        for i, mp in enumerate(mpcs):
            self._l[i, : mp.n_rows], self._u[i, : mp.n_rows] = mp.l_init, mp.u_init
        self._box_lo3 = np.tile(np.asarray(cfg.r_min_enu_m, dtype=np.float64), (n, 1))
        self._box_hi3 = np.tile(np.asarray(cfg.r_max_enu_m, dtype=np.float64), (n, 1))
        t_h = cfg.horizon_n * cfg.ts_s  # farthest reach off the free prediction: 1/2 a_max T^2
        self._reach_m = 0.5 * (cfg.f_max_n / cfg.mass_kg) * t_h**2 + 1.0
        self._faces = qp.thrust.faces
        self._z = np.zeros((b, n_var))  # [w; s = 0]: the unconstrained point
        self._free_ok = all(mp.separation_block is None for mp in mpcs)
        # A half-space vehicle on DAQP alone (no OSQP workspace whose warm start the solve
        # would move): the unconstrained point, where it keeps every row, is taken as it is.
        self._exact_free = [
            isinstance(mp.backend, DaqpBackend) and mp.rescue is None for mp in mpcs
        ]
        self._fp = np.empty((b, 3))
        self._lo3, self._hi3 = np.empty((b, n, 3)), np.empty((b, n, 3))  # merged soft bounds
        # Views of the thrust rows' bounds: (B, M, faces) and (B, M) of l and u.
        lo_t = self._l[:, 6 * n : 6 * n + self._nt].reshape(b, m_, -1)
        hi_t = self._u[:, 6 * n : 6 * n + self._nt].reshape(b, m_, -1)
        self._thr_hi_faces, self._thr_lo_fz, self._thr_hi_fz = (
            hi_t[:, :, :-1],
            lo_t[:, :, -1],
            hi_t[:, :, -1],
        )
        assert np.shares_memory(lo_t, self._l) and np.shares_memory(hi_t, self._u)
        self._l_thr, self._u_thr = (
            self._l[:, 6 * n : 6 * n + self._nt],
            self._u[:, 6 * n : 6 * n + self._nt],
        )

    def solve(
        self,
        xi: F64,
        u_prev_enu_m_s2: F64,
        ref_enu_m: F64,
        safe_lo_enu_m: F64,
        safe_hi_enu_m: F64,
        separation: Sequence[SeparationRows | None] | None = None,
    ) -> list[MpcStep]:
        """``FormationMpc.solve`` for every vehicle b: xi (B, nx), u_prev (B, 3), ref (B, N, 3),
        safe_lo/hi (B, 3) or (B, N, 3), separation one entry per vehicle (or None)."""
        b, n, nu, ns = self._b, self._n, self._nu, self._ns
        cfg, qp = self._cfg, self._qp
        L, U, Q = self._l, self._u, self._q
        F = _mv(qp.Phi, xi)  # (29)
        r = ref_enu_m.reshape(b, 3 * n)
        np.subtract(_mv(qp.GtPhi2eta, xi), _mv(qp.Gt2eta, r), out=Q[:, :nu])
        # Soft bounds per predicted output: box and collision rows merged.
        lo3 = np.maximum(self._box_lo3, safe_lo_enu_m.reshape(b, -1, 3), out=self._lo3)
        hi3 = np.minimum(self._box_hi3, safe_hi_enu_m.reshape(b, -1, 3), out=self._hi3)
        band = cfg.altitude_band_m
        if band > 0.0:  # altitude first: r_z - band <= y_z <= r_z + band, soft
            ref3 = ref_enu_m.reshape(b, n, 3)
            np.maximum(lo3[:, :, 2], ref3[:, :, 2] - band, out=lo3[:, :, 2])
            np.minimum(hi3[:, :, 2], ref3[:, :, 2] + band, out=hi3[:, :, 2])
        lo, hi = lo3.reshape(b, 3 * n), hi3.reshape(b, 3 * n)
        l_out, u_out = L[:, : 3 * n], U[:, 3 * n : 6 * n]
        np.subtract(lo, F, out=l_out)  # -G dU <= F - lo (32)-(34), softened by the slack
        np.subtract(hi, F, out=u_out)
        # The slack weight acts only on axes with a bound within reach of the free prediction F
        # (min(F - lo, hi - F) < reach at some step): an idle slack with a large weight carries
        # a large multiplier on its s >= 0 row, which slows ADMM down without changing the
        # solution.
        reach = self._reach_m
        in_reach = (l_out.reshape(b, n, 3).max(axis=1) > -reach) | (
            u_out.reshape(b, n, 3).min(axis=1) < reach
        )
        q_slack = Q[:, nu : nu + ns].reshape(b, -1, 3)
        np.multiply(in_reach[:, None, :], cfg.slack_weight_per_m, out=q_slack)
        self._thrust_bounds(u_prev_enu_m_s2)
        t0 = time.perf_counter()
        z = self._z  # [w; s = 0] per vehicle, w = -q_w: the unconstrained point
        np.negative(Q[:, :nu], out=z[:, :nu])
        free = self._unconstrained().tolist() if self._free_ok else None
        free_us = (time.perf_counter() - t0) * 1e6 / b
        # Per vehicle: the solution's w (B, nu), status, iterations, solver time, rescued.
        xw = z[:, :nu].copy()
        status = [SolveStatus.SOLVED] * b
        iters, times, rescued = [0] * b, [free_us] * b, [False] * b
        no_x = []
        for i, mp in enumerate(self.mpcs):
            if free is not None and free[i]:
                continue
            nv, nr = self._sizes[i]
            q_i, l_i, u_i = Q[i, :nv], L[i, :nr], U[i, :nr]
            sep = mp.separation_block
            if sep is not None:  # the block's A values change every step: no dense shortcut
                rows = None if separation is None else separation[i]
                rows = sep.idle_rows() if rows is None else rows
                exact_free = self._exact_free[i]
                data = sep.write(
                    rows, F[i], l_i, q_i, cfg.slack_weight_per_m, csc=not exact_free, u=u_i
                )
                if isinstance(mp.backend, OsqpBackend):
                    mp.backend.update_a(data[sep.data_idx], sep.data_idx)
                elif exact_free:
                    t1 = time.perf_counter()
                    if _keeps_rows(sep.A_dense, z[i, :nv], l_i, u_i):
                        times[i] = (time.perf_counter() - t1) * 1e6
                        continue  # DAQP's answer would be this point's w, bit for bit
            res, rescued[i] = self._solve_one(mp, q_i, l_i, u_i)
            status[i], iters[i], times[i] = res.status, res.iterations, res.solve_time_us
            if res.x is None:
                no_x.append(i)
            else:
                xw[i] = res.x[:nu]
        return self._finish(xw, no_x, status, iters, times, rescued, F, lo, hi, u_prev_enu_m_s2,
                            separation)  # fmt: skip

    def _thrust_bounds(self, u_prev_enu_m_s2: F64) -> None:
        """``ThrustRows.bounds_into`` for every vehicle: m a^T (u_prev + S_t dU + g e3) rows (the
        faces' lower bounds are -inf from the start and stay so)."""
        th = self._qp.thrust
        m = th.mass_kg
        fp = self._fp  # m (u_prev + g e3)
        np.multiply(m, u_prev_enu_m_s2, out=fp)
        fz = np.multiply(m, u_prev_enu_m_s2[:, 2] + th.g_m_s2, out=fp[:, 2])
        self._thr_hi_faces[...] = -_mv(self._faces, fp)[:, None, :]  # a_i^T m S_t dU <= -a_i^T f
        np.subtract(th.fz_min_n, fz[:, None], out=self._thr_lo_fz)
        np.subtract(th.fz_max_n, fz[:, None], out=self._thr_hi_fz)

    def _unconstrained(self) -> NDArray[np.bool_]:
        """Per vehicle: whether the unconstrained optimum keeps every row (then it is the QP's).

        The cost is separable: 1/2 |w|^2 + q_w'w (whitened, P_w = I) plus 1/2 c |s|^2 + q_s's
        with q_s >= 0, so w = -q_w and s = 0 minimise it over s >= 0 alone; if that point keeps
        every row, it is the QP's solution (the unconstrained optimum of a convex problem is
        optimal wherever it is feasible). OSQP's next solve starts from its own last solution:
        warm-started from this point with zero multipliers instead, it needed more iterations
        where rows came in, and Fig 9(b)'s lockstep and offline runs, which differ only in
        floating-point paths, then parted by 4.7 mm instead of 0.15 mm through rescue hand-overs.
        """
        az = _mv(self._qp.A_dense, self._z)
        bad = np.logical_or((az < self._l).any(axis=1), (az > self._u).any(axis=1))
        return np.asarray(~bad, dtype=np.bool_)

    def _solve_one(self, mp: FormationMpc, q: F64, l: F64, u: F64) -> tuple[QpResult, bool]:
        """The vehicle's solver, and its rescue solver when OSQP stopped early."""
        res = mp.backend.solve(q, l, u)
        if mp.rescue is None or res.status is SolveStatus.SOLVED:
            return res, False
        again = mp.rescue.solve(q, l, u)
        if again.status is not SolveStatus.SOLVED:
            return res, False
        # OSQP's next solve starts from the exact solution, not from its stopped iterate (else
        # one stop leads to the next: 80 % of Fig 9(b)'s rule-on steps were rescued; from
        # DAQP's x and multipliers, 9 %).
        if isinstance(mp.backend, OsqpBackend) and again.x is not None:
            mp.backend.warm_start(again.x, again.y)
        total = QpResult(
            again.x, again.status, res.iterations + again.iterations,
            res.solve_time_us + again.solve_time_us,
        )  # fmt: skip
        return total, True

    def _finish(
        self,
        xw: F64,
        no_x: list[int],
        status: list[SolveStatus],
        iters: list[int],
        times: list[float],
        rescued: list[bool],
        F: F64,
        lo: F64,
        hi: F64,
        u_prev: F64,
        separation: Sequence[SeparationRows | None] | None,
    ) -> list[MpcStep]:
        """Delta U = W w, the predicted outputs Y_N (27) and the rows' violations by them."""
        b, n = self._b, self._n
        qp = self._qp
        finite: list[bool] = np.asarray(np.isfinite(xw).all(axis=1), dtype=np.bool_).tolist()
        failed = no_x if all(finite) else [i for i in range(b) if i in no_x or not finite[i]]
        for i in failed:
            status[i] = SolveStatus.FAILED if status[i].usable else status[i]
        du = _mv(qp.W, xw)
        if failed:
            du[failed] = 0.0  # Delta U = 0 exactly (W 0 may hold -0.0)
        y = _mv(qp.G, du)
        y += F
        t_rows = _mv(qp.thrust.A, du)
        thr_lo = (self._l_thr - t_rows).max(axis=1).tolist()
        thr_hi = (t_rows - self._u_thr).max(axis=1).tolist()
        du_abs = np.abs(du).max(axis=1).tolist()
        y_lo = (lo - y).max(axis=1).tolist()
        y_hi = (y - hi).max(axis=1).tolist()
        u = u_prev + du[:, :3]
        y3 = y.reshape(b, n, 3)
        out = []
        for i, mp in enumerate(self.mpcs):
            viol = max(y_lo[i], y_hi[i], 0.0)
            sep = mp.separation_block
            if sep is not None:
                rows = None if separation is None else separation[i]
                rows = sep.idle_rows() if rows is None else rows
                viol = max(viol, sep.violation_m(rows, y3[i]))
            du_i = mp.delta_u_max_now_m_s2  # the step's bound (cfg's, or the binding rows')
            out.append(
                MpcStep(
                    u[i],
                    du[i],
                    status[i],
                    iters[i],
                    times[i],
                    viol,
                    rescued[i],
                    max(thr_lo[i], thr_hi[i], 0.0),
                    max(0.0, du_abs[i] - du_i) if du_i > 0 else 0.0,
                    y3[i],
                    du_abs[i] < math.inf,
                )  # fmt: skip
            )
        return out
