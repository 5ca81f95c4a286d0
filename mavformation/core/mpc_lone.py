"""One vehicle's control step (``FormationMpc.solve``, the SIL agents) without the batch's stacks.

The same operations as ``core.mpc_batch`` on one vehicle's 1-D views, so that a lone step gives
the bits of the same vehicle's step in a swarm's batch (tests/core/test_mpc_batch.py): every
matrix-vector product is the same BLAS gemv (``np.dot(M, x)``), element-wise operations and
max/min reductions are exact in any layout, and scalar arithmetic on Python floats is the same
IEEE double arithmetic as numpy's on one element. What is cut is the per-step overhead: no
stacked arrays of one row, results written into preallocated buffers (``out=``), reductions of
two rows in one call, the collision bounds of one axis each (3,) broadcast instead of tiled
(N, 3) when neither a per-step bound nor the altitude band needs the tiles. A half-space
vehicle (``separation_rule = "halfspace"``, never the unconstrained shortcut) takes the batch's
path.
"""

from __future__ import annotations

import math
import time
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import NDArray

from mavformation.core.mpc_batch import MpcBatch, MpcStep
from mavformation.core.qp_backends import SolveStatus
from mavformation.core.separation import SeparationRows

if TYPE_CHECKING:
    from mavformation.core.mpc import FormationMpc

F64 = NDArray[np.float64]

_SOLVED = SolveStatus.SOLVED
_FAILED = SolveStatus.FAILED


class LoneMpc(MpcBatch):
    """``mpc`` as a batch of one, stepped on 1-D views of the batch's rows."""

    def __init__(self, mpc: FormationMpc) -> None:
        super().__init__([mpc])
        cfg, qp = self._cfg, self._qp
        n, nu, ns, m_ = self._n, self._nu, self._ns, cfg.control_horizon_m
        self._mp = mpc
        self._halfspace = mpc.separation_block is not None
        self._l1, self._u1, self._q1, self._z1 = self._l[0], self._u[0], self._q[0], self._z[0]
        self._lo_out = self._l1[: 3 * n].reshape(n, 3)  # lo - F (32)-(34)
        self._hi_out = self._u1[3 * n : 6 * n].reshape(n, 3)  # hi - F
        self._qw, self._zw = self._q1[:nu], self._z1[:nu]
        self._qs = self._q1[nu : nu + ns].reshape(-1, 3)
        self._box_lo = np.asarray(cfg.r_min_enu_m, dtype=np.float64)
        self._box_hi = np.asarray(cfg.r_max_enu_m, dtype=np.float64)
        self._band = cfg.altitude_band_m
        self._hi_faces = self._thr_hi_faces[0]  # (M, faces) views of u
        self._lo_fz, self._hi_fz = self._thr_lo_fz[0], self._thr_hi_fz[0]
        self._minus_one = np.full((m_, 1), -1.0)  # -1 x is -x, bit for bit
        self._l_thr1, self._u_thr1 = self._l_thr[0], self._u_thr[0]
        rows = self._l1.shape[0]
        self._outside = np.empty(2 * rows, dtype=np.bool_)  # A z < l, A z > u
        self._thr_viol = np.empty((2, self._nt))  # l - T dU, T dU - u
        self._y_viol = np.empty((2, n, 3))  # lo - y, y - hi
        self._du_abs = np.empty(nu)
        th = qp.thrust
        self._m_kg, self._g, self._fz_min, self._fz_max = (
            th.mass_kg, th.g_m_s2, th.fz_min_n, th.fz_max_n,
        )  # fmt: skip
        self._w_slack = cfg.slack_weight_per_m
        self._du_max = cfg.delta_u_max_m_s2

    def solve_one(
        self,
        xi: F64,
        u_prev_enu_m_s2: F64,
        ref_enu_m: F64,
        safe_lo_enu_m: F64,
        safe_hi_enu_m: F64,
        separation: SeparationRows | None = None,
    ) -> MpcStep:
        """``MpcBatch.solve`` of this one vehicle (its arguments without the batch axis)."""
        xi = np.asarray(xi, dtype=np.float64)
        u_prev = np.asarray(u_prev_enu_m_s2, dtype=np.float64)
        ref = np.asarray(ref_enu_m, dtype=np.float64)
        lo_s = np.asarray(safe_lo_enu_m, dtype=np.float64)
        hi_s = np.asarray(safe_hi_enu_m, dtype=np.float64)
        if self._halfspace:
            return self.solve(
                xi[None], u_prev[None], ref[None], lo_s[None], hi_s[None], (separation,)
            )[0]
        qp, n = self._qp, self._n
        F = np.dot(qp.Phi, xi)  # (29)
        np.subtract(np.dot(qp.GtPhi2eta, xi), np.dot(qp.Gt2eta, ref.reshape(-1)), out=self._qw)
        # Soft bounds: box and collision rows merged, per axis (3,) or per step (N, 3).
        if lo_s.ndim == 1 and hi_s.ndim == 1 and self._band <= 0.0:
            lo, hi = np.maximum(self._box_lo, lo_s), np.minimum(self._box_hi, hi_s)
        else:
            lo = np.maximum(self._box_lo, lo_s.reshape(-1, 3), out=self._lo3[0])
            hi = np.minimum(self._box_hi, hi_s.reshape(-1, 3), out=self._hi3[0])
            band = self._band
            if band > 0.0:  # altitude first: r_z - band <= y_z <= r_z + band, soft
                ref_z = ref.reshape(n, 3)[:, 2]
                np.maximum(lo[:, 2], ref_z - band, out=lo[:, 2])
                np.minimum(hi[:, 2], ref_z + band, out=hi[:, 2])
        F3 = F.reshape(n, 3)
        np.subtract(lo, F3, out=self._lo_out)
        np.subtract(hi, F3, out=self._hi_out)
        # The slack weight on axes with a bound within reach of F (MpcBatch.solve).
        reach, w = self._reach_m, self._w_slack
        lo_max = np.maximum.reduce(self._lo_out, axis=0).tolist()
        hi_min = np.minimum.reduce(self._hi_out, axis=0).tolist()
        self._qs[...] = [float(lo_max[a] > -reach or hi_min[a] < reach) * w for a in range(3)]
        # Thrust rows (MpcBatch._thrust_bounds): m a^T (u_prev + S_t dU + g e3).
        m = self._m_kg
        ux, uy, uz = u_prev.tolist()
        fz = m * (uz + self._g)
        np.multiply(self._minus_one, np.dot(self._faces, np.array([m * ux, m * uy, fz])),
                    out=self._hi_faces)  # fmt: skip
        self._lo_fz[...] = self._fz_min - fz
        self._hi_fz[...] = self._fz_max - fz
        t0 = time.perf_counter()
        z, l1, u1 = self._z1, self._l1, self._u1
        np.negative(self._qw, out=self._zw)  # [w; s = 0], w = -q_w: the unconstrained point
        az = np.dot(qp.A_dense, z)
        rows = az.shape[0]
        outside = self._outside
        np.less(az, l1, out=outside[:rows])
        np.greater(az, u1, out=outside[rows:])
        free = not outside.any()
        status, iters, rescued, no_x = _SOLVED, 0, False, False
        solve_us = (time.perf_counter() - t0) * 1e6
        if free:
            xw = self._zw.copy()
        else:
            res, rescued = self._solve_one(self._mp, self._q1, l1, u1)
            status, iters, solve_us = res.status, res.iterations, res.solve_time_us
            if res.x is None:
                xw, no_x = self._zw.copy(), True
            else:
                xw = np.array(res.x[: self._nu])
        return self._finish_one(xw, no_x, status, iters, solve_us, rescued, F, lo, hi, u_prev)

    def _finish_one(
        self,
        xw: F64,
        no_x: bool,
        status: SolveStatus,
        iters: int,
        solve_us: float,
        rescued: bool,
        F: F64,
        lo: F64,
        hi: F64,
        u_prev: F64,
    ) -> MpcStep:
        """``MpcBatch._finish`` of this one vehicle."""
        qp = self._qp
        failed = no_x or not np.isfinite(xw).all()
        if failed and status.usable:
            status = _FAILED
        du = np.dot(qp.W, xw)
        if failed:
            du[:] = 0.0  # Delta U = 0 exactly (W 0 may hold -0.0)
        y = np.dot(qp.G, du)
        y += F
        t_rows = np.dot(qp.thrust.A, du)
        tv = self._thr_viol
        np.subtract(self._l_thr1, t_rows, out=tv[0])
        np.subtract(t_rows, self._u_thr1, out=tv[1])
        thr_lo, thr_hi = np.maximum.reduce(tv, axis=1).tolist()
        du_abs = float(np.maximum.reduce(np.abs(du, out=self._du_abs)))
        y3 = y.reshape(self._n, 3)
        yv = self._y_viol
        np.subtract(lo, y3, out=yv[0])
        np.subtract(y3, hi, out=yv[1])
        y_lo, y_hi = np.maximum.reduce(yv.reshape(2, -1), axis=1).tolist()
        du_max = self._du_max
        return MpcStep(
            u_prev + du[:3], du, status, iters, solve_us, max(y_lo, y_hi, 0.0), rescued,
            max(thr_lo, thr_hi, 0.0), max(0.0, du_abs - du_max) if du_max > 0 else 0.0, y3,
            du_abs < math.inf,
        )  # fmt: skip
