"""The position and velocity the MPC's incremental state (23) is built from, when the
vehicle's own velocity cannot be trusted.

In (22)-(26) the measured velocity enters only as Delta v(k) = v(k) - v(k-1), and the prediction
carries Delta v(k) / Ts on as an acceleration for the whole horizon (the incremental form's
integral action). Any wander of the reported velocity that the vehicle does not make reaches the
QP as an acceleration it answers at once. PX4's EKF2 on SIH reports a velocity that wanders off
the truth by 0.1-0.3 m/s at 0.3-2 Hz in flight, while its position follows the truth's velocity
to ~0.05 m/s (docs/real_autopilots.md, "What the agent sees").

``PositionObserver`` (``velocity_from_position_tau_s`` = T > 0) estimates r and v from the
reported *position* alone, with the MPC's own model as the predictor (the lagged accelerations
and delayed commands of ``InnerLoopObserver``, the command u(k-1) flown over the sample
interval gap), per axis an alpha-beta observer:

    r_p, v_p = [Ad x_hat(k-1) + Bd u(k-1)]_{r, v}      (scaled to the interval gap)
    r_hat = r_p + a (r(k) - r_p),   v_hat = v_p + (b / gap) (r(k) - r_p)

with both poles of its error dynamics z^2 - (2 - a - b) z + (1 - a) at lambda = exp(-gap / T):
a = 1 - lambda^2, b = (1 - lambda)^2. What the model explains passes without lag; a constant
acceleration c it does not explain (drag, a tilt bias) leaves r_hat lambda^2 c gap^2 / b behind
and Delta v_hat converged to c gap, so Delta v still carries it (integral action kept).
T = 0: the vehicle's r and v.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from mavformation.core.model import interleave, lagged_model

F64 = NDArray[np.float64]
Triple = tuple[float, float, float]
_R_ROWS, _V_ROWS = [0, 2, 4], [1, 3, 5]


class PositionObserver:
    def __init__(self, ts_s: float, tau_s: Triple, delay_steps: int, observer_tau_s: float) -> None:
        Ad, Bd, _ = lagged_model(ts_s, tau_s, delay_steps)
        self._Ad = np.ascontiguousarray(Ad[:6, :])
        self._Bd = np.ascontiguousarray(Bd[:6, :])
        self._ts_s = ts_s
        self._tau_s = observer_tau_s
        self._r: F64 | None = None  # r_hat(k-1), v_hat(k-1)
        self._v = np.zeros(3)

    @property
    def enabled(self) -> bool:
        return self._tau_s > 0.0

    def update(
        self, pos_enu_m: F64, vel_enu_m_s: F64, z_prev: F64, u_prev_enu_m_s2: F64, gap_s: float
    ) -> tuple[F64, F64]:
        """(r_hat(k), v_hat(k)) from the reported r(k) (v(k) only to start, and when off);
        ``z_prev``: x(k-1)'s inner-loop states, ``u_prev``: the command flown since,
        ``gap_s``: the sample interval."""
        if self._tau_s <= 0.0 or self._r is None or gap_s <= 0.0:
            self._r = np.array(pos_enu_m, dtype=np.float64)
            self._v = np.array(vel_enu_m_s, dtype=np.float64)
            return self._r.copy(), self._v.copy()
        x_prev = interleave(self._r, self._v)
        nxt = self._Ad @ np.concatenate([x_prev, z_prev]) + self._Bd @ u_prev_enu_m_s2
        pred = x_prev + (gap_s / self._ts_s) * (nxt - x_prev)
        r_p, v_p = pred[_R_ROWS], pred[_V_ROWS]
        lam = math.exp(-gap_s / self._tau_s)
        a, b = 1.0 - lam * lam, (1.0 - lam) ** 2
        e = pos_enu_m - r_p
        self._r = r_p + a * e
        self._v = v_p + (b / gap_s) * e
        return self._r.copy(), self._v.copy()
