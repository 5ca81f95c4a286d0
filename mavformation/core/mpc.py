"""The paper's incremental-input MPC (27)-(35) as one OSQP problem, built once per flight.

Decision variable z = [Delta U (3M); s (3)]: the input increments of (27) and one slack per axis
(two with an inner loop in the model: ``early_steps``) for the soft rows (position box +
collision avoidance), penalised linearly (an exact L-inf penalty: with a weight above the rows'
multipliers the soft optimum equals the hard one whenever the hard problem is feasible, and a
command always comes out when it is not). Thrust rows stay hard.
Only q, l and u change from step to step; the sparsity of P and A never does.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from mavformation.core.mpc_batch import MpcBatch, MpcStep
from mavformation.core.mpc_lone import LoneMpc
from mavformation.core.mpc_matrices import early_steps, qp_matrices
from mavformation.core.params import MpcConfig
from mavformation.core.qp_backends import DaqpBackend, OsqpBackend, QpBackend, SolveStatus
from mavformation.core.separation import SeparationRows, slack_coefficients, step_indices
from mavformation.core.separation_qp import SeparationBlock, extend_qp

__all__ = ["FormationMpc", "MpcBatch", "MpcStep", "SolveStatus", "early_steps"]

F64 = NDArray[np.float64]


class FormationMpc:
    """One vehicle's controller; thread-unsafe, one instance per vehicle.

    It owns the vehicle's QP workspace (OSQP warm-started from its own last solution, or DAQP)
    and the constant parts of q, l, u; the per-step arithmetic is ``core.mpc_batch``'s, for this
    vehicle alone (``solve``) or for a swarm of them (``MpcBatch``).
    """

    def __init__(self, cfg: MpcConfig, separation_neighbours: int = 0) -> None:
        """``separation_neighbours``: the row budget of ``separation_rule = "halfspace"`` (the
        vehicle's rule count; 0 with the paper's rule)."""
        self.cfg = cfg
        n, m = cfg.horizon_n, cfg.control_horizon_m
        self.qp = qp = qp_matrices(cfg)  # shared by every vehicle with this cfg (read-only)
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
                P,
                self._A,
                qp.G,
                qp.W,
                separation_neighbours,
                steps,
                cfg.slack_quad_weight,
                slack_coefficients(steps, n, cfg.separation_slack_exponent),
                cfg.delta_u_max_m_s2 if cfg.delta_u_max_m_s2 > 0 else np.inf,
                cfg.separation_delta_u_max_m_s2,
            )
            P, self._A = self._sep.P, self._sep.A_csc
            P_dense, A_dense = self._sep.P_dense, self._sep.A_dense
        self.separation_block = self._sep
        n_base_rows = qp.A.shape[0]
        ns = qp.n_slack
        n_rows = self._A.shape[0]
        # The rows that do not change per step: s >= 0 and |Delta u| <= delta_u_max (+-inf when
        # off); the rest is written by every step.
        self.l_init = np.full(n_rows, -np.inf)
        self.u_init = np.full(n_rows, np.inf)
        du_max = cfg.delta_u_max_m_s2 if cfg.delta_u_max_m_s2 > 0 else np.inf
        self.l_init[n_base_rows - nu - ns : n_base_rows - nu] = 0.0
        self.l_init[n_base_rows - nu : n_base_rows] = -du_max
        self.u_init[n_base_rows - nu : n_base_rows] = du_max
        if self._sep is not None:  # sigma_j >= 0, after the half-space rows
            self.l_init[self._sep.row0 + self._sep.n_rows :] = 0.0
        for arr in (self.l_init, self.u_init):
            arr.flags.writeable = False
        self.backend: QpBackend
        self.rescue: QpBackend | None = None
        if cfg.solver == "daqp":
            self.backend = DaqpBackend(P_dense, A_dense, max_iter=cfg.osqp_max_iter)
        else:
            if cfg.rescue_solver == "daqp":
                self.rescue = DaqpBackend(P_dense, A_dense, max_iter=cfg.osqp_max_iter)
            self.backend = OsqpBackend(
                P,
                self._A,
                self.l_init,
                self.u_init,
                eps_abs=cfg.osqp_eps_abs,
                eps_rel=cfg.osqp_eps_rel,
                max_iter=cfg.osqp_max_iter if self.rescue is None else cfg.rescue_after_iter,
            )
        self._backend = self.backend  # (the name white-box tests reach the workspace by)
        self._one: LoneMpc | None = None  # this vehicle's lone step (made on first use)

    @property
    def delta_u_max_now_m_s2(self) -> float:
        """The |Delta u| bound of the last step (0: none): delta_u_max_m_s2, or
        separation_delta_u_max_m_s2 on a step whose half-space rows bound."""
        sep = self._sep
        if sep is None or sep.du_binding_m_s2 <= 0.0:
            return self.cfg.delta_u_max_m_s2
        du = float(sep.du_now[0])
        return du if du < np.inf else 0.0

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
        one = self._one
        if one is None:
            one = self._one = LoneMpc(self)
        return one.solve_one(
            xi, u_prev_enu_m_s2, ref_enu_m, safe_lo_enu_m, safe_hi_enu_m, separation
        )
