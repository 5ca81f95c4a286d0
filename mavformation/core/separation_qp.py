"""The half-space rows of ``core.separation`` inside the MPC's QP (docs/mpc.md).

The QP of ``core.mpc`` is extended once, at construction, by a fixed block:

- K more variables sigma_j (one slack per budgeted neighbour), after the paper's slacks;
- K S rows  nu_s^T G_s W w + c_s sigma_j >= rhs_s - nu_s^T F_s  (G_s, F_s: the prediction
  (28)-(29) at step k+s; c_s of ``core.separation.slack_coefficients``), then K rows
  sigma_j >= 0.

Every coefficient of the block is a structural nonzero of A, so a step changes A's values (the
normals), never its sparsity; an idle row has l = -inf.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import scipy.sparse as sp
from numpy.typing import NDArray

from mavformation.core.separation import SeparationRows

F64 = NDArray[np.float64]


@dataclass(frozen=True)
class SeparationBlock:
    """Where the block sits in the extended QP, and what each step needs to fill it."""

    k_max: int
    steps: NDArray[np.int64]  # (S,) 1-based predicted steps
    gw: F64  # (S, 3, nu): G_s W, the whitened prediction at the rows' steps
    row0: int  # first half-space row
    slack0: int  # first sigma column
    data_idx: NDArray[np.int64]  # (K S nu,) positions of the coefficients in A_csc.data
    A_csc: sp.csc_matrix  # the extended A (values rewritten each step)
    A_dense: F64  # the same, dense, for DAQP (this vehicle's own copy)
    P: sp.csc_matrix
    P_dense: F64
    # |Delta u| bound of the step (m/s^2): du_base on every step, du_binding (> 0) instead on a
    # step whose rows bind (``SeparationRows.binding``); du_now[0] is the last step's.
    du_base_m_s2: float = np.inf
    du_binding_m_s2: float = 0.0
    du_now: F64 = field(default_factory=lambda: np.full(1, np.inf))

    @property
    def n_rows(self) -> int:
        return self.k_max * int(self.steps.size)

    def idle_rows(self) -> SeparationRows:
        """Every row parked (no neighbour active this step)."""
        n_s = int(self.steps.size)
        normal = np.zeros((self.k_max, n_s, 3))
        normal[:, :, 0] = 1.0
        return SeparationRows(
            normal, np.full((self.k_max, n_s), -np.inf), np.zeros(self.k_max, dtype=bool)
        )

    def coefficients(self, rows: SeparationRows) -> F64:
        """(K S, nu): nu_s^T G_s W for every row."""
        c: F64 = np.einsum("ksa,san->ksn", rows.normal_enu, self.gw)
        return c.reshape(self.n_rows, -1)

    def write(
        self,
        rows: SeparationRows,
        F_enu_m: F64,
        l: F64,
        q: F64,
        weight: float,
        *,
        csc: bool = True,
        u: F64 | None = None,
    ) -> F64:
        """Write this step's coefficients into A (both copies; the dense one alone with ``csc``
        False: a DAQP vehicle), the rows' lower bounds into l and the slacks' weights into q,
        and with ``du_binding_m_s2`` the step's |Delta u| bound into l and u; returns A_csc's
        values for OSQP."""
        c = self.coefficients(rows)
        nu_dim = c.shape[1]
        r0, n = self.row0, self.n_rows
        self.A_dense[r0 : r0 + n, :nu_dim] = c
        data: F64 = self.A_csc.data
        if csc:
            data[self.data_idx] = c.ravel()
        f_s = F_enu_m.reshape(-1, 3)[self.steps - 1]  # (S, 3)
        nf = np.einsum("ksa,sa->ks", rows.normal_enu, f_s)
        l[r0 : r0 + n] = (rows.rhs_m - nf).ravel()  # -inf stays -inf
        if self.du_binding_m_s2 > 0.0 and u is not None:  # the |Delta u| rows end at row0
            du = self.du_binding_m_s2 if rows.binding else self.du_base_m_s2
            nu_rows = self.gw.shape[2]
            l[r0 - nu_rows : r0] = -du
            u[r0 - nu_rows : r0] = du
            self.du_now[0] = du
        w = max(weight, rows.slack_weight_per_m)  # exact: above the rows' multipliers
        q[self.slack0 : self.slack0 + self.k_max] = np.where(rows.active, w, 0.0)
        return data

    def violation_m(self, rows: SeparationRows, y_enu_m: F64) -> float:
        """Largest predicted violation of the active rows by the outputs y (N, 3)."""
        if not rows.active.any():
            return 0.0
        ys = y_enu_m.reshape(-1, 3)[self.steps - 1]
        gap = rows.rhs_m - np.einsum("ksa,sa->ks", rows.normal_enu, ys)
        return max(0.0, float(gap[rows.active].max()))


def extend_qp(
    P: sp.csc_matrix,
    A: sp.csc_matrix,
    G: F64,
    W: F64,
    k_max: int,
    steps: NDArray[np.int64],
    slack_quad_weight: float,
    slack_coef: F64 | None = None,
    du_base_m_s2: float = np.inf,
    du_binding_m_s2: float = 0.0,
) -> SeparationBlock:
    """The extended (P, A) with the half-space block appended (rows at the end, sigma columns
    after the existing variables); ``slack_coef`` (S,): c_s of each step's rows (None: 1);
    ``du_base_m_s2`` / ``du_binding_m_s2``: the |Delta u| bound without and with binding rows
    (A's last rows before the block; du_binding 0: never rewritten)."""
    nu = W.shape[0]
    n_row, n_var = A.shape
    n_s = int(steps.size)
    n_sep = k_max * n_s
    gw = np.stack([G[3 * (s - 1) : 3 * s] @ W for s in steps.tolist()])  # (S, 3, nu)
    # Coefficient rows: a structural entry for every (row, w column), marked for the index map.
    coef = sp.coo_matrix(
        (
            np.arange(1, n_sep * nu + 1, dtype=np.float64),
            (np.repeat(np.arange(n_sep), nu), np.tile(np.arange(nu), n_sep)),
        ),
        shape=(n_sep, n_var),
    )
    slack_cols = sp.coo_matrix(
        (np.zeros(n_sep), (np.arange(n_sep), np.repeat(np.arange(k_max), n_s))),
        shape=(n_sep, k_max),
    )
    marker = sp.bmat(
        [
            [sp.csc_matrix(A.shape), sp.csc_matrix((n_row, k_max))],
            [coef, slack_cols],
            [sp.csc_matrix((k_max, n_var)), sp.csc_matrix((k_max, k_max))],
        ],
        format="csc",
    )
    # The values: old rows, placeholder coefficients (1.0, rewritten every step), sigma entries.
    ones = sp.coo_matrix((np.ones(n_sep * nu), (coef.row, coef.col)), shape=(n_sep, n_var))
    c_s = np.ones(n_s) if slack_coef is None else np.asarray(slack_coef, dtype=np.float64)
    slack_c = sp.coo_matrix((np.tile(c_s, k_max), (slack_cols.row, slack_cols.col)), (n_sep, k_max))
    A_ext = sp.bmat(
        [
            [A, None],
            [ones, slack_c],
            [None, sp.eye(k_max)],
        ],
        format="csc",
    )
    A_ext.sort_indices()
    marker = _same_pattern(marker, A_ext)
    pos = np.nonzero(marker.data >= 1.0)[0]
    order = np.argsort(marker.data[pos])
    data_idx = pos[order].astype(np.int64)
    assert data_idx.size == n_sep * nu
    P_ext = sp.block_diag([P, slack_quad_weight * sp.eye(k_max)], format="csc")
    return SeparationBlock(
        k_max=k_max,
        steps=steps,
        gw=gw,
        row0=n_row,
        slack0=n_var,
        data_idx=data_idx,
        A_csc=A_ext,
        A_dense=np.ascontiguousarray(A_ext.toarray()),
        P=P_ext,
        P_dense=np.ascontiguousarray(P_ext.toarray()),
        du_base_m_s2=du_base_m_s2,
        du_binding_m_s2=du_binding_m_s2,
        du_now=np.full(1, du_base_m_s2),
    )


def _same_pattern(marker: sp.csc_matrix, A: sp.csc_matrix) -> sp.csc_matrix:
    """``marker``'s values on exactly A's sparsity pattern (0 where marker has none)."""
    out = A.copy()
    out.data[:] = 0.0
    m = marker.tocoo()
    lookup = {(int(r), int(c)): float(v) for r, c, v in zip(m.row, m.col, m.data, strict=True)}
    rows = out.indices
    for c in range(out.shape[1]):
        for p in range(out.indptr[c], out.indptr[c + 1]):
            out.data[p] = lookup.get((int(rows[p]), c), 0.0)
    return out
