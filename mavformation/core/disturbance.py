"""An unseen acceleration on each axis, estimated and carried over the horizon as a known input
(offset-free MPC: Pannocchia and Rawlings 2003, Maeder, Borrelli and Morari 2009).

The model of (13)-(29) with the inner loop (core/model.py) gets a constant input d per ENU axis
[m/s^2] that the agent does not command: a push, drag, or the acceleration PX4's estimator tilt
error leans the true thrust into (docs/real_autopilots_ekf.md):

    x(k+1) = Ad x(k) + Bd u(k) + E d(k),   d(k+1) = d(k),   y(k) = C x(k)

with E the zero-order hold of an acceleration (r += Ts^2/2 d, v += Ts d). Per axis the
observer (``disturbance_observer_tau_s`` = T > 0) estimates [r, v, d] from the reported
position only, the model's lagged accelerations and delayed commands coming from
``InnerLoopObserver`` (exact for the model), over the vehicle's sample interval h:

    [r_p, v_p] = [Ad x_hat(k-1) + Bd u(k-1)]_{r, v} + [h^2/2, h] d_hat(k-1),  e = r(k) - r_p
    r_hat = r_p + g e,   v_hat = v_p + (b / h) e,   d_hat = d_hat(k-1) + (k / h^2) e

with all three poles of its error dynamics at lambda = exp(-h / T) (a fading-memory filter of
degree 2): g = 1 - lambda^3, b = 1.5 (1 - lambda)^2 (1 + lambda), k = (1 - lambda)^3. A
constant d is estimated without offset; r_hat and v_hat then do not lag it. Bandwidth: 1 / T
per pole, so d_hat settles to a step of d in ~3 T (tests/core/test_disturbance.py).

How d_hat enters the velocity form (23): the increment Delta x(k) = x(k) - x(k-1) is built
against the state x_v(k-1) that the model with d_hat maps onto x_hat(k) in one step,
x_hat(k) = Ad x_v(k-1) + Bd u(k-1) + E d_hat. Then Delta x(k+1) = Ad Delta x(k) + Bd Delta u(k)
is the model with d = d_hat held over the horizon, so Phi xi of (28) is the free response with
d_hat as a known constant input; G, the rows and the cost are unchanged.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from mavformation.core.model import interleave, lagged_model

F64 = NDArray[np.float64]
Triple = tuple[float, float, float]
_R_ROWS, _V_ROWS = [0, 2, 4], [1, 3, 5]


def gains(lam: float) -> tuple[float, float, float]:
    """(g, b, k) of the update above, all three poles at ``lam``."""
    one = 1.0 - lam
    return 1.0 - lam**3, 1.5 * one * one * (1.0 + lam), one**3


class DisturbanceObserver:
    def __init__(self, ts_s: float, tau_s: Triple, delay_steps: int, observer_tau_s: float) -> None:
        Ad, Bd, _ = lagged_model(ts_s, tau_s, delay_steps)
        self._Ad = np.ascontiguousarray(Ad[:6, :])
        self._Bd = np.ascontiguousarray(Bd[:6, :])
        # [r v] of x(k) = A_rv [r v](k-1) + (the rest): per axis [[1, Ts], [0, 1]]
        self._A_rv_inv = np.linalg.inv(Ad[:6, :6])
        self._ts_s = ts_s
        self._tau_s = observer_tau_s
        self._r: F64 | None = None  # r_hat(k-1), v_hat(k-1), d_hat(k-1)
        self._v = np.zeros(3)
        self._d = np.zeros(3)

    @property
    def enabled(self) -> bool:
        return self._tau_s > 0.0

    def estimate_m_s2(self) -> F64:
        """d_hat(k) [m/s^2, ENU], read-only copy."""
        return self._d.copy()

    def _model_step(self, r: F64, v: F64, z_prev: F64, u_prev_enu_m_s2: F64) -> F64:
        """[Ad x + Bd u]_{r, v} over one Ts, without d (interleaved rx vx ry vy rz vz)."""
        out: F64 = self._Ad @ np.concatenate([interleave(r, v), z_prev])
        return out + self._Bd @ u_prev_enu_m_s2

    def update(
        self, pos_enu_m: F64, vel_enu_m_s: F64, z_prev: F64, u_prev_enu_m_s2: F64, gap_s: float
    ) -> tuple[F64, F64]:
        """(r_hat(k), v_hat(k)) from the reported r(k) (v(k) only to start, d_hat = 0 then);
        ``z_prev``: x(k-1)'s inner-loop states, ``u_prev``: the command flown since,
        ``gap_s``: the sample interval (the model step scaled to it, as core.state_filter)."""
        if self._r is None or gap_s <= 0.0:
            self._r = np.array(pos_enu_m, dtype=np.float64)
            self._v = np.array(vel_enu_m_s, dtype=np.float64)
            return self._r.copy(), self._v.copy()
        x_prev = interleave(self._r, self._v)
        nxt = self._model_step(self._r, self._v, z_prev, u_prev_enu_m_s2)
        pred = x_prev + (gap_s / self._ts_s) * (nxt - x_prev)
        r_p = pred[_R_ROWS] + 0.5 * gap_s * gap_s * self._d
        v_p = pred[_V_ROWS] + gap_s * self._d
        g, b, k = gains(math.exp(-gap_s / self._tau_s))
        e = np.asarray(pos_enu_m, dtype=np.float64) - r_p
        self._r = r_p + g * e
        self._v = v_p + (b / gap_s) * e
        self._d = self._d + (k / (gap_s * gap_s)) * e
        return self._r.copy(), self._v.copy()

    def virtual_previous(
        self, z_prev: F64, u_prev_enu_m_s2: F64
    ) -> tuple[list[float], list[float]]:
        """(r_v, v_v) of x_v(k-1): x_hat(k) = Ad x_v(k-1) + Bd u(k-1) + E d_hat over one Ts,
        with ``z_prev`` = z(k-1) and ``u_prev`` = u(k-1) of the increment (23) is built from."""
        assert self._r is not None, "update() first"
        ts = self._ts_s
        zero = np.zeros(3)
        rest = self._model_step(zero, zero, z_prev, u_prev_enu_m_s2)  # A_rz z + B_rv u
        e_d = interleave(0.5 * ts * ts * self._d, ts * self._d)
        x_v = self._A_rv_inv @ (interleave(self._r, self._v) - rest - e_d)
        return x_v[_R_ROWS].tolist(), x_v[_V_ROWS].tolist()
