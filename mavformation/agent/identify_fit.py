"""Fit of a vehicle's command-to-acceleration response: first-order lag and pure delay per axis.

Model (the lag-aware MPC's, ``[controller] inner_loop_tau_s`` / ``inner_loop_delay_steps``): the
acceleration follows the command ``u`` (zero-order hold from the time of the state it answers)
after a pure delay ``d`` through a first-order lag ``tau``, with a gain ``K`` and a constant
offset ``b`` (hover-thrust error, trim):

    a(t) = K L_tau[u](t - d) + b - c v(t),   L_tau: the lag  tau x' + x = u
    v(t) = v0 + b (t - t0) + K y_{tau,d}(t) - c P(t),   y = integral L_tau[u](. - d),
                                                          P = integral v (measured)

c [1/s] is a linear drag per unit mass (PX4 SIH: SIH_KDV / SIH_MASS = 1/s by default; our ideal
vehicle: 0). For fixed (tau, d) the velocity is linear in (v0, b, K, c): least squares, profiled
out. (tau, d)
are searched on a grid; each one's confidence interval is where the profiled residual stays
below SSR_min + chi2_1(95 %) sigma^2 n / n_eff (likelihood ratio; n_eff from the residuals'
lag-1 autocorrelation, because a vehicle's velocity noise is not white). The fit is pure
(numpy, scipy) and knows nothing of MAVLink.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

F64 = NDArray[np.float64]

CHI2_1_95 = 3.841  # chi-square quantile, 1 degree of freedom, 95 %
FINE_DT_S = 0.002  # integration step of the model
MIN_EXPLAINED = 0.9  # share of the velocity's variance the commands must explain ("excited")


class FitError(ValueError):
    """The data do not identify the response; the message says why."""


@dataclass(frozen=True)
class FitBounds:
    """Search grid and plausible ranges. tau_max_s/delay_max_s: grid ends [s]; gain_range: K."""

    tau_max_s: float = 0.8
    delay_max_s: float = 0.4
    grid_step_s: float = 0.005
    gain_range: tuple[float, float] = (0.6, 1.4)

    def __post_init__(self) -> None:
        if not (0 < self.grid_step_s <= 0.05):
            raise ValueError(f"grid_step_s: must be in (0, 0.05] s, got {self.grid_step_s!r}")
        for name in ("tau_max_s", "delay_max_s"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 4 * self.grid_step_s):
                raise ValueError(f"{name}: must be >= 4 grid steps, got {v!r}")
        lo, hi = self.gain_range
        if not 0 < lo < 1 < hi:
            raise ValueError(f"gain_range: must satisfy 0 < lo < 1 < hi, got {self.gain_range!r}")


@dataclass(frozen=True)
class AxisFit:
    """One axis: lag tau_s, delay_s, their 95 % intervals, gain K, offset b [m/s^2], noise."""

    tau_s: float
    delay_s: float
    tau_ci_s: tuple[float, float]
    delay_ci_s: tuple[float, float]
    lag_sum_s: float  # tau + d: the response's mean delay, determined better than either
    lag_sum_ci_s: tuple[float, float]
    gain: float
    offset_m_s2: float
    drag_1_s: float  # c: linear drag per unit mass
    sigma_m_s: float  # residual velocity noise
    explained: float  # share of the velocity variance (beyond v0 + b t) explained by K y
    n_samples: int
    n_eff: float


def _lagged_integrals(t_cmd_s: F64, u: F64, t0_s: float, n_fine: int, tau_s: float) -> F64:
    """Y(t0 + i dt) = integral_t0 L_tau[u] on the fine grid (u held from each command time)."""
    t_fine = t0_s + FINE_DT_S * np.arange(n_fine)
    idx = np.searchsorted(t_cmd_s, t_fine, side="right") - 1
    u_fine = u[np.clip(idx, 0, len(u) - 1)]
    if tau_s <= 0.0:
        a = u_fine
    else:  # exact discretisation of tau a' + a = u under zero-order hold
        alpha = math.exp(-FINE_DT_S / tau_s)
        from scipy.signal import lfilter, lfilter_zi  # ~1 s to import: only a fit needs it

        num, den = [0.0, 1.0 - alpha], [1.0, -alpha]  # a[i] = alpha a[i-1] + (1-alpha) u[i-1]
        a, _ = lfilter(num, den, u_fine, zi=lfilter_zi(num, den) * float(u[0]))
    return np.concatenate(([0.0], np.cumsum(a[:-1]) * FINE_DT_S))


def fit_axis(
    t_cmd_s: F64,
    u_cmd: F64,
    t_meas_s: F64,
    v_meas_m_s: F64,
    bounds: FitBounds | None = None,
    drag: bool = True,
) -> AxisFit:
    """Fit tau, d, K, b, v0 to commands (t_cmd_s, u_cmd) [m/s^2] and velocities [m/s].

    Raises FitError when the commands do not explain the velocity (not excited), when the
    optimum or an interval reaches a grid end (no convergence), or when K is implausible."""
    b = bounds or FitBounds()
    t_cmd_s, u_cmd = np.asarray(t_cmd_s, float), np.asarray(u_cmd, float)
    t_meas_s, v = np.asarray(t_meas_s, float), np.asarray(v_meas_m_s, float)
    if len(t_cmd_s) < 10 or len(t_meas_s) < 20:
        raise FitError(f"too few samples ({len(t_cmd_s)} commands, {len(t_meas_s)} velocities)")
    if np.any(np.diff(t_cmd_s) < 0) or np.any(np.diff(t_meas_s) < 0):
        raise FitError("sample times must not decrease")
    if float(np.ptp(u_cmd)) < 1e-3:
        raise FitError("the commanded acceleration never changed: nothing excites the vehicle")
    t0 = float(t_cmd_s[0])
    keep = t_meas_s >= t0
    t_meas_s, v = t_meas_s[keep], v[keep]
    n = len(v)
    n_fine = int(math.ceil((t_meas_s[-1] - t0) / FINE_DT_S)) + 2
    taus = np.arange(0.0, b.tau_max_s + 1e-9, b.grid_step_s)
    delays = np.arange(0.0, b.delay_max_s + 1e-9, b.grid_step_s)
    # columns 1, (t - t0) and P = integral v, orthonormalised: projected out of v and every y
    P = np.concatenate(([0.0], np.cumsum(np.diff(t_meas_s) * 0.5 * (v[1:] + v[:-1]))))
    cols = [np.ones(n), t_meas_s - t0] + ([-P] if drag else [])
    base = np.column_stack(cols)
    Q, _ = np.linalg.qr(base)
    v_perp = v - Q @ (Q.T @ v)
    vv = float(v_perp @ v_perp)
    if vv <= 0.0:
        raise FitError("the velocity never changed beyond a constant acceleration")
    ssr = np.empty((len(taus), len(delays)))
    gains = np.empty_like(ssr)
    pos = (t_meas_s - t0)[:, None] - delays[None, :]  # model time of each sample, per delay
    for i, tau in enumerate(taus):
        Y = _lagged_integrals(t_cmd_s, u_cmd, t0, n_fine, float(tau))
        # Y(t - d): before t0 the vehicle was at steady state under u[0]: Y = u0 (t - t0)
        Yd = np.where(pos >= 0, np.interp(pos, FINE_DT_S * np.arange(n_fine), Y), u_cmd[0] * pos)
        Yp = Yd - Q @ (Q.T @ Yd)
        yy = np.einsum("ij,ij->j", Yp, Yp)
        yv = Yp.T @ v_perp
        with np.errstate(divide="ignore", invalid="ignore"):
            k = np.where(yy > 0, yv / yy, 0.0)
        gains[i] = k
        ssr[i] = vv - k * yv
    i0, j0 = np.unravel_index(int(np.argmin(ssr)), ssr.shape)
    ssr_min = max(float(ssr[i0, j0]), 1e-300)
    explained = 1.0 - ssr_min / vv
    gain = float(gains[i0, j0])
    # residuals at the optimum: noise level and its lag-1 autocorrelation
    tau_opt, d_opt = float(taus[i0]), float(delays[j0])
    Y = _lagged_integrals(t_cmd_s, u_cmd, t0, n_fine, tau_opt)
    p = t_meas_s - t0 - d_opt
    yd = np.where(p >= 0, np.interp(p, FINE_DT_S * np.arange(n_fine), Y), u_cmd[0] * p)
    A = np.column_stack([base, yd])
    coef, *_ = np.linalg.lstsq(A, v, rcond=None)
    res = v - A @ coef
    sigma = math.sqrt(ssr_min / max(n - 3 - len(cols), 1))
    r1 = float(res[:-1] @ res[1:] / max(res @ res, 1e-300))
    r1 = min(max(r1, 0.0), 0.99)
    n_eff = n * (1.0 - r1) / (1.0 + r1)
    if explained < MIN_EXPLAINED:
        raise FitError(
            f"the commands explain only {explained:.0%} of the velocity change (need "
            f"{MIN_EXPLAINED:.0%}): the vehicle was not excited, or it does not follow them"
        )
    lo, hi = b.gain_range
    if not lo <= gain <= hi:
        raise FitError(f"gain K = {gain:.3f} outside the plausible [{lo:g}, {hi:g}]")
    limit = ssr_min + CHI2_1_95 * sigma**2 * n / n_eff
    inside = ssr <= limit
    tau_in = taus[np.any(inside, axis=1)]
    d_in = delays[np.any(inside, axis=0)]
    sums = taus[:, None] + delays[None, :]
    s_in = sums[inside]
    if tau_in.max() >= taus[-1] or tau_opt >= taus[-1]:
        raise FitError(f"the lag does not converge: tau reaches the grid end {taus[-1]:g} s")
    if d_in.max() >= delays[-1] or d_opt >= delays[-1]:
        raise FitError(f"the delay does not converge: d reaches the grid end {delays[-1]:g} s")
    return AxisFit(
        tau_s=tau_opt,
        delay_s=d_opt,
        tau_ci_s=(float(tau_in.min()), float(tau_in.max())),
        delay_ci_s=(float(d_in.min()), float(d_in.max())),
        lag_sum_s=tau_opt + d_opt,
        lag_sum_ci_s=(float(s_in.min()), float(s_in.max())),
        gain=float(coef[-1]),
        offset_m_s2=float(coef[1]),
        drag_1_s=float(coef[2]) if drag else 0.0,
        sigma_m_s=sigma,
        explained=explained,
        n_samples=n,
        n_eff=n_eff,
    )


def simulate_velocity(
    t_cmd_s: F64, u_cmd: F64, t_meas_s: F64, tau_s: float, delay_s: float,
    gain: float = 1.0, offset_m_s2: float = 0.0, v0_m_s: float = 0.0, drag_1_s: float = 0.0,
) -> F64:  # fmt: skip
    """The model's velocity at t_meas_s (for tests): v' = K L_tau[u](t - d) + b - c v, Euler
    on the fine grid."""
    t0 = float(t_cmd_s[0])
    n_fine = int(math.ceil((float(t_meas_s[-1]) - t0) / FINE_DT_S)) + 2
    Y = _lagged_integrals(np.asarray(t_cmd_s), np.asarray(u_cmd), t0, n_fine, tau_s)
    grid = FINE_DT_S * np.arange(n_fine)
    p = grid - delay_s
    yd = np.where(p >= 0, np.interp(p, grid, Y), u_cmd[0] * p)
    a_in = np.diff(yd, append=yd[-1]) / FINE_DT_S  # the lagged, delayed command
    v = np.empty(n_fine)
    v[0] = v0_m_s
    for i in range(n_fine - 1):
        v[i + 1] = v[i] + FINE_DT_S * (gain * a_in[i] + offset_m_s2 - drag_1_s * v[i])
    return np.asarray(np.interp(np.asarray(t_meas_s) - t0, grid, v))
