"""The paper's incremental-input MPC (27)-(35) as one OSQP problem, built once per flight.

Decision variable z = [Delta U (3M); s (3)]: the input increments of (27) and one slack per axis
(two with an inner loop in the model: ``early_steps``) for the soft rows (position box +
collision avoidance), penalised linearly (an exact L-inf penalty: with a weight above the rows'
multipliers the soft optimum equals the hard one whenever the hard problem is feasible, and a
command always comes out when it is not). Thrust rows stay hard.
Only q, l and u change from step to step; the sparsity of P and A never does.
"""

from __future__ import annotations

import functools
import math
import time
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
from numpy.typing import NDArray

from mavformation.core.constraints import ThrustRows, thrust_rows
from mavformation.core.model import prediction_matrices
from mavformation.core.params import MpcConfig
from mavformation.core.qp_backends import (
    DaqpBackend,
    OsqpBackend,
    QpBackend,
    QpResult,
    SolveStatus,
)
from mavformation.core.separation import SeparationRows, step_indices
from mavformation.core.separation_qp import SeparationBlock, extend_qp

__all__ = ["FormationMpc", "MpcStep", "SolveStatus"]

F64 = NDArray[np.float64]


@dataclass(frozen=True)
class MpcStep:
    """One solve. u is u*(k) = u*(k-1) + Delta u*(k) (m/s^2, ENU)."""

    u_enu_m_s2: F64
    delta_u: F64  # (3M,) Delta U*
    status: SolveStatus
    iterations: int
    solve_time_us: float  # OSQP's own solve timer
    max_violation_m: float  # largest predicted violation of the soft rows, m
    rescued: bool  # OSQP stopped early and the rescue solver's exact solution is used
    hard_violation_n: float  # largest violation of the thrust rows by this Delta U, N
    delta_u_violation_m_s2: float  # largest excess of |Delta u| over delta_u_max (0 when off)
    predicted_y_enu_m: F64  # (N, 3) Y_N of (27)


class FormationMpc:
    """One vehicle's controller; thread-unsafe, one instance per vehicle."""

    def __init__(self, cfg: MpcConfig, separation_neighbours: int = 0) -> None:
        """``separation_neighbours``: the row budget of ``separation_rule = "halfspace"`` (the
        vehicle's rule count; 0 with the paper's rule)."""
        self.cfg = cfg
        n, m = cfg.horizon_n, cfg.control_horizon_m
        self._n, self._m = n, m
        qp = _qp_matrices(cfg)  # shared by every vehicle with this cfg (read-only)
        self.G, self.Phi, self.thrust = qp.G, qp.Phi, qp.thrust
        self._GtG2, self._W, self._Gt2eta, self._GtPhi2eta = qp.GtG2, qp.W, qp.Gt2eta, qp.GtPhi2eta
        self._A = qp.A
        P = qp.P
        P_dense, A_dense = qp.P_dense, qp.A_dense
        nu = 3 * m
        self._sep: SeparationBlock | None = None
        if cfg.separation_rule == "halfspace" and separation_neighbours > 0:
            steps = step_indices(n, cfg.separation_rows_per_neighbour)
            self._sep = extend_qp(
                P, self._A, qp.G, qp.W, separation_neighbours, steps, cfg.slack_quad_weight
            )
            P, self._A = self._sep.P, self._sep.A_csc
            P_dense, A_dense = self._sep.P_dense, self._sep.A_dense
        n_base_rows = qp.A.shape[0]
        # The slack weight enters q only on axes with a finite soft bound (see solve()), so that an
        # idle slack does not carry a huge multiplier that slows ADMM down.
        ns = qp.n_slack
        self._q = np.zeros(self._A.shape[1])
        n_rows = self._A.shape[0]
        self._l = np.full(n_rows, -np.inf)
        self._u = np.full(n_rows, np.inf)
        du_max = cfg.delta_u_max_m_s2 if cfg.delta_u_max_m_s2 > 0 else np.inf
        self._l[n_base_rows - nu - ns : n_base_rows - nu] = 0.0
        self._l[n_base_rows - nu : n_base_rows] = -du_max
        self._u[n_base_rows - nu : n_base_rows] = du_max
        if self._sep is not None:  # sigma_j >= 0, after the half-space rows
            self._l[self._sep.row0 + self._sep.n_rows :] = 0.0
        self._rows_out = 3 * n
        self._rows_thr = self.thrust.A.shape[0]
        # Farthest a vehicle can leave its free prediction within the horizon: 1/2 a_max T^2.
        t_h = cfg.horizon_n * cfg.ts_s
        self._reach_m = 0.5 * (cfg.f_max_n / cfg.mass_kg) * t_h**2 + 1.0
        self._box_lo = np.tile(np.asarray(cfg.r_min_enu_m, dtype=np.float64), n)
        self._box_hi = np.tile(np.asarray(cfg.r_max_enu_m, dtype=np.float64), n)
        # Per-step work arrays and views into l/u (solve() writes them in place, no allocation).
        self._F = np.empty(3 * n)
        self._lo, self._hi = np.empty((n, 3)), np.empty((n, 3))
        nt = self._rows_thr
        self._l_out, self._u_out = self._l[: 3 * n], self._u[3 * n : 6 * n]
        self._l_thr, self._u_thr = self._l[6 * n : 6 * n + nt], self._u[6 * n : 6 * n + nt]
        self._q_du, self._q_slack = self._q[:nu], self._q[nu : nu + ns].reshape(-1, 3)
        self._t_rows = np.empty(nt)
        self._box_lo3, self._box_hi3 = self._box_lo.reshape(n, 3), self._box_hi.reshape(n, 3)
        self._lo_flat, self._hi_flat = self._lo.reshape(3 * n), self._hi.reshape(3 * n)
        self._l_out3, self._u_out3 = self._l_out.reshape(n, 3), self._u_out.reshape(n, 3)
        self._l_thr_mt = self._l_thr.reshape(m, -1)  # (M, faces + 1) views for bounds_into
        self._u_thr_mt = self._u_thr.reshape(m, -1)
        assert np.shares_memory(self._l_thr_mt, self._l) and np.shares_memory(
            self._u_thr_mt, self._u
        )
        self._nu = nu
        self._z0 = np.zeros(nu + ns)  # the unconstrained point [w; s = 0] (_unconstrained)
        self._az = np.empty(n_rows)
        self._A_dense = qp.A_dense
        self._backend: QpBackend
        self._rescue: QpBackend | None = None
        if cfg.solver == "daqp":
            self._backend = DaqpBackend(P_dense, A_dense, max_iter=cfg.osqp_max_iter)
        else:
            if cfg.rescue_solver == "daqp":
                self._rescue = DaqpBackend(P_dense, A_dense, max_iter=cfg.osqp_max_iter)
            self._backend = OsqpBackend(
                P,
                self._A,
                self._l,
                self._u,
                eps_abs=cfg.osqp_eps_abs,
                eps_rel=cfg.osqp_eps_rel,
                max_iter=cfg.osqp_max_iter if self._rescue is None else cfg.rescue_after_iter,
            )

    @property
    def n_variables(self) -> int:
        return int(self._A.shape[1])

    @property
    def n_rows(self) -> int:
        return int(self._A.shape[0])

    def solve(
        self,
        xi: F64,
        u_prev_enu_m_s2: F64,
        ref_enu_m: F64,
        safe_lo_enu_m: F64,
        safe_hi_enu_m: F64,
        separation: SeparationRows | None = None,
    ) -> MpcStep:
        """Solve (35) s.t. (32) and Problem 1's rows.

        xi: incremental state of (23), (9,) for the paper's model, more with the inner loop's
        states (``core.inner_loop``); ref_enu_m: (N, 3) references [r_d]_N for k+1..k+N;
        safe_lo/hi: merged collision bounds, per axis (3,) from ``collision_bounds`` or per
        predicted step (N, 3) from ``neighbour_motion_bounds``; separation: this step's
        half-spaces (``separation_rule = "halfspace"``, ``core.separation``).
        """
        n, nu = self._n, 3 * self._m
        F = np.dot(self.Phi, xi, out=self._F)  # (29)
        r = ref_enu_m.reshape(3 * n)
        np.subtract(self._GtPhi2eta @ xi, self._Gt2eta @ r, out=self._q_du)
        # Soft bounds per predicted output: box and collision rows merged ((n, 3) broadcast).
        np.maximum(self._box_lo3, safe_lo_enu_m, out=self._lo)
        np.minimum(self._box_hi3, safe_hi_enu_m, out=self._hi)
        band = self.cfg.altitude_band_m
        if band > 0.0:  # altitude first: r_z - band <= y_z <= r_z + band, soft
            ref3 = ref_enu_m.reshape(n, 3)
            np.maximum(self._lo[:, 2], ref3[:, 2] - band, out=self._lo[:, 2])
            np.minimum(self._hi[:, 2], ref3[:, 2] + band, out=self._hi[:, 2])
        lo, hi = self._lo_flat, self._hi_flat
        np.subtract(lo, F, out=self._l_out)  # -G dU <= F - lo (32)-(34), softened by the slack
        np.subtract(hi, F, out=self._u_out)
        # The slack weight acts only on axes with a bound within reach of the free prediction F
        # over the horizon (min(F - lo, hi - F) < reach at some step): an idle slack with a large
        # weight carries a large multiplier on its s >= 0 row, which slows ADMM down without
        # changing the solution.
        reach = self._reach_m
        in_reach = (self._l_out3.max(axis=0) > -reach) | (self._u_out3.min(axis=0) < reach)
        np.multiply(in_reach, self.cfg.slack_weight_per_m, out=self._q_slack)
        self.thrust.bounds_into(u_prev_enu_m_s2, self._l_thr_mt, self._u_thr_mt)
        sep = self._sep
        res = None
        if sep is not None:  # the block's A values change every step: no dense shortcut
            if separation is None:
                separation = sep.idle_rows()
            data = sep.write(separation, F, self._l, self._q, self.cfg.slack_weight_per_m)
            if isinstance(self._backend, OsqpBackend):
                self._backend.update_a(data[sep.data_idx], sep.data_idx)
        else:
            res = self._unconstrained()
        if res is None:
            res = self._backend.solve(self._q, self._l, self._u)
        rescued = False
        if self._rescue is not None and res.status is not SolveStatus.SOLVED:
            again = self._rescue.solve(self._q, self._l, self._u)
            if again.status is SolveStatus.SOLVED:
                # OSQP's next solve starts from the exact solution, not from its stopped
                # iterate (else one stop leads to the next: 80 % of Fig 9(b)'s rule-on steps
                # were rescued; from DAQP's x and multipliers, 9 %).
                if isinstance(self._backend, OsqpBackend) and again.x is not None:
                    self._backend.warm_start(again.x, again.y)
                res = QpResult(
                    again.x, again.status, res.iterations + again.iterations,
                    res.solve_time_us + again.solve_time_us,
                )  # fmt: skip
                rescued = True
        status = res.status
        x = res.x
        if x is None or not np.isfinite(x[:nu]).all():
            status = SolveStatus.FAILED if status.usable else status
            du = np.zeros(nu)
        else:
            du = self._W @ x[:nu]
        y = self.G @ du
        y += F
        t_rows = np.dot(self.thrust.A, du, out=self._t_rows)
        hard_viol = max(
            float((self._l_thr - t_rows).max()), float((t_rows - self._u_thr).max()), 0.0
        )
        du_max = self.cfg.delta_u_max_m_s2
        du_viol = max(0.0, float(np.abs(du).max()) - du_max) if du_max > 0 else 0.0
        viol = max(float((lo - y).max()), float((y - hi).max()), 0.0)
        if sep is not None and separation is not None:
            viol = max(viol, sep.violation_m(separation, y))
        return MpcStep(
            u_enu_m_s2=u_prev_enu_m_s2 + du[:3],
            delta_u=du,
            status=status,
            iterations=res.iterations,
            solve_time_us=res.solve_time_us,
            max_violation_m=viol,
            rescued=rescued,
            hard_violation_n=hard_viol,
            delta_u_violation_m_s2=du_viol,
            predicted_y_enu_m=y.reshape(n, 3),
        )

    def _unconstrained(self) -> QpResult | None:
        """The exact optimum when no row binds, else None (the solver is needed).

        The cost is separable: 1/2 |w|^2 + q_w'w (whitened, P_w = I) plus 1/2 c |s|^2 + q_s's
        with q_s >= 0, so w = -q_w and s = 0 minimise it over s >= 0 alone; if that point keeps
        every row, it is the QP's solution (the unconstrained optimum of a convex problem is
        optimal wherever it is feasible). OSQP's next solve starts from its own last solution:
        warm-started from this point with zero multipliers instead, it needed more iterations
        where rows came in, and Fig 9(b)'s lockstep and offline runs, which differ only in
        floating-point paths, then parted by 4.7 mm instead of 0.15 mm through rescue hand-overs.
        """
        t0 = time.perf_counter()
        z = self._z0
        np.negative(self._q_du, out=z[: self._nu])
        az = np.dot(self._A_dense, z, out=self._az)
        if (az < self._l).any() or (az > self._u).any():
            return None
        dt_us = (time.perf_counter() - t0) * 1e6
        return QpResult(z.copy(), SolveStatus.SOLVED, 0, dt_us)


@dataclass(frozen=True)
class _QpMatrices:
    """Everything of the QP that depends on the config only (arrays read-only)."""

    G: F64
    Phi: F64
    thrust: ThrustRows
    GtG2: F64
    W: F64
    Gt2eta: F64
    GtPhi2eta: F64
    P: sp.csc_matrix
    A: sp.csc_matrix
    P_dense: F64  # for DAQP (dense; shared, never written)
    A_dense: F64
    n_slack: int  # 3 (one per axis), or 6 with the inner loop's early window (see early_steps)


def early_steps(cfg: MpcConfig) -> int:
    """Predicted steps k+1..k+K whose soft rows get their own slack per axis (0: none).

    With an inner loop the first d + tau/Ts predicted outputs hardly respond to Delta U (at
    t = tau after the delay a lag has moved the vehicle (1/2 - 1/e) / (1/2) = 26 % as far as the
    paper's model would): a violation predicted there is one the vehicle cannot avoid. Under one
    L-inf slack per axis it would set s and make every later violation up to s free, so that a
    neighbour closing in is avoided only once the whole horizon is beyond s. K = d + ceil(tau/Ts)
    for the slowest axis; 0 for the paper's model.
    """
    tau_max = max(cfg.inner_loop_tau_s)
    if tau_max == 0.0 and cfg.inner_loop_delay_steps == 0:
        return 0
    k = cfg.inner_loop_delay_steps + math.ceil(tau_max / cfg.ts_s)
    return min(k, cfg.horizon_n - 1)


@functools.lru_cache(maxsize=16)
def _qp_matrices(cfg: MpcConfig) -> _QpMatrices:
    """Prediction (28)-(29), cost (35) and rows of the QP, built once per config: a swarm's
    vehicles share one copy (less setup, and one copy in cache instead of one per vehicle)."""
    n, m = cfg.horizon_n, cfg.control_horizon_m
    G, Phi = prediction_matrices(cfg.ts_s, n, m, cfg.inner_loop_tau_s, cfg.inner_loop_delay_steps)
    phi_max = math.radians(cfg.phi_max_deg)
    thrust = thrust_rows(
        m, cfg.pyramid_faces, phi_max, cfg.f_min_n, cfg.f_max_n, cfg.mass_kg, cfg.g_m_s2
    )
    nu = 3 * m
    # Cost (35) with Q = eta I, R = rho I, as 1/2 z'Pz + q'z.
    GtG2 = 2.0 * cfg.eta * (G.T @ G)
    P_u = GtG2 + 2.0 * cfg.rho * np.eye(nu)
    # Whitened variables w = L^T Delta U (P_u = L L^T): the same QP with an identity Hessian,
    # which ADMM converges on in far fewer iterations than on the ill-conditioned G^T G.
    L = np.linalg.cholesky(P_u)
    W = np.linalg.inv(L.T)  # Delta U = W w
    W[np.abs(W) < 1e-14] = 0.0
    k_early = early_steps(cfg)
    ns = 3 if k_early == 0 else 6  # slacks: [late (3), early (3)]: the late are the paper's
    P = sp.block_diag([sp.eye(nu), cfg.slack_quad_weight * sp.eye(ns)], format="csc")
    Gt2eta = W.T @ (2.0 * cfg.eta * G.T)
    GtPhi2eta = Gt2eta @ Phi
    # Rows: output lower (3N), output upper (3N), thrust (M (faces + 1)), slack >= 0 (ns),
    # increment bounds |Delta u| <= delta_u_max (3M; +-inf when off).
    E = np.tile(np.eye(3), (n, 1))  # row r of the outputs -> slack of its axis
    if ns == 6:  # steps 1..K -> the early slacks (columns 3..5), K+1..N -> the late ones
        E = np.hstack([E, np.zeros_like(E)])
        E[: 3 * k_early] = E[: 3 * k_early, [3, 4, 5, 0, 1, 2]]
    zeros_t = np.zeros((thrust.A.shape[0], ns))
    A = np.block(
        [
            [G @ W, E],
            [G @ W, -E],
            [thrust.A @ W, zeros_t],
            [np.zeros((ns, nu)), np.eye(ns)],
            [W, np.zeros((nu, ns))],
        ]
    )
    A_csc = sp.csc_matrix(A)
    out = _QpMatrices(
        G, Phi, thrust, GtG2, W, Gt2eta, GtPhi2eta, P, A_csc,
        np.ascontiguousarray(P.toarray()), np.ascontiguousarray(A_csc.toarray()), ns,
    )  # fmt: skip
    for arr in (G, Phi, thrust.A, GtG2, W, Gt2eta, GtPhi2eta):  # (daqp needs writable buffers)
        arr.flags.writeable = False
    return out
