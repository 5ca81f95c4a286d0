"""Everything of the MPC's QP (27)-(35) that depends on the config only, built once per config.

Decision variable z = [w (3M); s]: the whitened input increments (Delta U = W w) and the soft
rows' slacks; rows [output lower (3N); output upper (3N); thrust (M (faces + 1)); s >= 0;
|Delta u| <= delta_u_max (3M)] (see core.mpc).
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
from numpy.typing import NDArray

from mavformation.core.constraints import ThrustRows, thrust_rows
from mavformation.core.model import prediction_matrices
from mavformation.core.params import MpcConfig

__all__ = ["QpMatrices", "early_steps", "qp_matrices"]

F64 = NDArray[np.float64]


@dataclass(frozen=True)
class QpMatrices:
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
def qp_matrices(cfg: MpcConfig) -> QpMatrices:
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
    out = QpMatrices(
        G, Phi, thrust, GtG2, W, Gt2eta, GtPhi2eta, P, A_csc,
        np.ascontiguousarray(P.toarray()), np.ascontiguousarray(A_csc.toarray()), ns,
    )  # fmt: skip
    for arr in (G, Phi, thrust.A, GtG2, W, Gt2eta, GtPhi2eta):  # (daqp needs writable buffers)
        arr.flags.writeable = False
    return out
