"""QP solvers behind one small interface: OSQP (the default) and DAQP (optional).

Both solve  min 1/2 x'Px + q'x  s.t.  l <= A x <= u  for matrices fixed at construction; only
q, l, u change per call. Each maps its own status codes to :class:`SolveStatus`.
"""

from __future__ import annotations

import enum
import time
from dataclasses import dataclass
from typing import Protocol

import numpy as np
import osqp
import scipy.sparse as sp
from numpy.typing import NDArray

F64 = NDArray[np.float64]


class SolveStatus(enum.Enum):
    """Our own vocabulary for the solver's outcome; the agent decides what to do with it."""

    SOLVED = "solved"
    INACCURATE = "inaccurate"  # solved to reduced accuracy: usable
    MAX_ITER = "max_iter"
    TIME_LIMIT = "time_limit"
    INFEASIBLE = "infeasible"  # only hard thrust rows can make it so
    FAILED = "failed"

    @property
    def usable(self) -> bool:
        return self in (SolveStatus.SOLVED, SolveStatus.INACCURATE)


@dataclass(frozen=True)
class QpResult:
    x: F64 | None
    status: SolveStatus
    iterations: int
    solve_time_us: float
    y: F64 | None = None  # the rows' multipliers in OSQP's sign convention, if given


class QpBackend(Protocol):
    def solve(self, q: F64, l: F64, u: F64) -> QpResult: ...


_OSQP_STATUS = {
    1: SolveStatus.SOLVED,
    2: SolveStatus.INACCURATE,
    3: SolveStatus.INFEASIBLE,
    4: SolveStatus.INFEASIBLE,
    5: SolveStatus.FAILED,
    6: SolveStatus.FAILED,
    7: SolveStatus.MAX_ITER,
    8: SolveStatus.TIME_LIMIT,
}


class OsqpBackend:
    """OSQP, set up once (fixed sparsity), warm-started from the previous solution."""

    def __init__(
        self,
        P: sp.csc_matrix,
        A: sp.csc_matrix,
        l: F64,
        u: F64,
        *,
        eps_abs: float,
        eps_rel: float,
        max_iter: int,
    ) -> None:
        self._solver = osqp.OSQP()
        self._solver.setup(
            P,
            np.zeros(P.shape[0]),
            A,
            l,
            u,
            verbose=False,
            eps_abs=eps_abs,
            eps_rel=eps_rel,
            max_iter=max_iter,
            warm_starting=True,
            polishing=False,
            check_termination=5,
            # A fixed interval: OSQP's default (0) times its own setup, which makes the iterates,
            # and so the offline runs, depend on the machine's load.
            adaptive_rho_interval=25,
        )
        # update() as osqp.OSQP.update does it (bounds clipped to OSQP's infinity), without its
        # per-call constant lookups and derivative cache (~10 us): the extension's own call.
        self._inf = float(self._solver.constant("OSQP_INFTY"))
        self._l_buf = np.empty(A.shape[0])
        self._u_buf = np.empty(A.shape[0])

    def solve(self, q: F64, l: F64, u: F64) -> QpResult:
        ext = self._solver._solver
        ext.update_data_vec(
            q=q,
            l=np.maximum(l, -self._inf, out=self._l_buf),
            u=np.minimum(u, self._inf, out=self._u_buf),
        )
        # The extension's solver directly: osqp.OSQP.solve() copies every info field and four
        # result vectors into namespaces on each call (~15 us); only x and three fields are used.
        ext.solve()
        info = ext.info
        x = ext.solution.x  # a fresh array (the extension copies it out)
        x = None if x is None else np.asarray(x, dtype=np.float64)
        status = _OSQP_STATUS.get(int(info.status_val), SolveStatus.FAILED)
        return QpResult(x, status, int(info.iter), float(info.solve_time) * 1e6)

    def update_a(self, values: F64, idx: NDArray[np.int64]) -> None:
        """New values for A's entries at ``idx`` of its CSC data (the sparsity is fixed)."""
        self._solver.update(Ax=values, Ax_idx=idx)

    def warm_start(self, x: F64, y: F64 | None = None) -> None:
        """Start the next solve from ``x`` (and duals ``y``; else OSQP's own are kept)."""
        if y is None:
            self._solver.warm_start(x=x)
        else:
            self._solver.warm_start(x=x, y=y)


class DaqpBackend:
    """DAQP (dual active-set, dense): exact on this small QP; needs the optional `daqp` package."""

    _BIG = 1e30  # DAQP's infinity

    def __init__(self, P: sp.csc_matrix | F64, A: sp.csc_matrix | F64, *, max_iter: int) -> None:
        """P, A sparse or already dense (dense ones are used as they are, not copied)."""
        import daqp  # optional dependency: imported only when chosen

        self._daqp = daqp
        self._H = np.ascontiguousarray(P if isinstance(P, np.ndarray) else P.toarray())
        self._A = np.ascontiguousarray(A if isinstance(A, np.ndarray) else A.toarray())
        self._max_iter = max_iter
        self._bu = np.empty(A.shape[0])
        self._bl = np.empty(A.shape[0])

    def solve(self, q: F64, l: F64, u: F64) -> QpResult:
        big = self._BIG  # clip to +-big (np.clip's Python wrapper costs more than two ufuncs)
        bu = np.maximum(np.minimum(u, big, out=self._bu), -big, out=self._bu)
        bl = np.maximum(np.minimum(l, big, out=self._bl), -big, out=self._bl)
        t0 = time.perf_counter()
        x, _, flag, info = self._daqp.solve(self._H, q, self._A, bu, bl, iter_limit=self._max_iter)
        dt_us = (time.perf_counter() - t0) * 1e6
        if flag in (1, 2):
            status = SolveStatus.SOLVED
        elif flag == -1:
            status = SolveStatus.INFEASIBLE
        elif flag == -4:
            status = SolveStatus.MAX_ITER
        else:
            status = SolveStatus.FAILED
        iters = int(info["iterations"]) if isinstance(info, dict) else 0
        lam = info.get("lam") if isinstance(info, dict) else None  # l <= Ax <= u: OSQP's y
        y = None if lam is None else np.asarray(lam, dtype=np.float64)
        return QpResult(np.asarray(x, dtype=np.float64), status, iters, dt_us, y)
