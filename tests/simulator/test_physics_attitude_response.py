"""Closed attitude loop: step responses and bandwidth against the linearised model.

Linear model per axis (small angles): the PD law gives torque = I (wn^2 e - 2 zeta wn omega) and
the rotor speed lags its command with time constant tau; linearising thrust kf w^2 about hover,
the torque lags the same way, so angle / command = wn^2 / (tau s^3 + s^2 + 2 zeta wn s + wn^2).
The comparisons use LINEAR_CHECK (wn 25 rad/s, zeta 0.9, tau 20 ms; poles -18.8 and
-15.6 +- 37.7j), a loop that stays inside the rotors' torque limits for a 10 deg step. The faster
project defaults (wn 60 rad/s, tau 10 ms) saturate the mixer on a 10 deg step, so for them the
small-signal bandwidth is measured with a 1 deg input and their large steps only bounded.
Run with -s to see the measured figures.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from numpy.typing import ArrayLike, NDArray
from scipy import signal

from sim_vehicles.physics.airframe import Airframe
from sim_vehicles.physics.attitude_control import AttitudeThrustCmd
from sim_vehicles.physics.params import VehicleParams

LINEAR_CHECK = {"att_natural_freq_rad_s": 25.0, "att_damping": 0.9, "motor_time_constant_s": 0.02}


def _roll(q: NDArray[np.float64]) -> float:
    w, x, y, z = q
    return math.atan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))


def _yaw(q: NDArray[np.float64]) -> float:
    w, x, y, z = q
    return math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))


def _q_axis(axis: str, angle: float) -> tuple[float, float, float, float]:
    c, s = math.cos(angle / 2), math.sin(angle / 2)
    return (c, s, 0.0, 0.0) if axis == "roll" else (c, 0.0, 0.0, s)


def _linear_model(p: VehicleParams, axis: str) -> signal.TransferFunction:
    wn, z = (
        (p.att_natural_freq_rad_s, p.att_damping)
        if axis == "roll"
        else (p.yaw_natural_freq_rad_s, p.yaw_damping)
    )
    return signal.TransferFunction([wn**2], [p.motor_time_constant_s, 1.0, 2 * z * wn, wn**2])


def _step_metrics(t_in: ArrayLike, y_in: ArrayLike, target: float) -> tuple[float, float, float]:
    """(time to first reach 95 %, 5 % settling time, overshoot fraction)."""
    t, y = np.asarray(t_in, dtype=np.float64), np.asarray(y_in, dtype=np.float64)
    t95 = float(t[np.argmax(y >= 0.95 * target)])
    outside = np.nonzero(np.abs(y - target) > 0.05 * abs(target))[0]
    t_settle = float(t[outside[-1] + 1]) if outside.size else 0.0
    return t95, t_settle, float(max(0.0, y.max() / target - 1.0))


@pytest.mark.parametrize(("axis", "deg"), [("roll", 10.0), ("yaw", 10.0)])
def test_step_response_matches_linearised_loop(axis: str, deg: float) -> None:
    """10 deg step from hover: 95 % reached within 10 % of the linear model's time (roll:
    0.120 s; yaw: 0.49 s; an ideal 2nd order without motor lag gives 0.161 s / 0.50 s,
    i.e. ~3.9 / wn), settled within 5 % from then on, overshoot below 2 %."""
    p = VehicleParams(**LINEAR_CHECK)
    a = Airframe(p, pos_ned_m=(0.0, 0.0, -100.0), ground_z_ned_m=None)
    target = math.radians(deg)
    cmd = AttitudeThrustCmd(_q_axis(axis, target), p.hover_thrust_norm)
    angle = _roll if axis == "roll" else _yaw
    dt, t_end = 0.001, 1.5
    ts = np.arange(1, round(t_end / dt) + 1) * dt
    ys = np.empty_like(ts)
    for k in range(ts.size):
        a.step(cmd, dt)
        ys[k] = angle(a.state.q_ned_frd)
    tl, yl = signal.step(_linear_model(p, axis), T=ts)
    t95, t_settle, overshoot = _step_metrics(ts, ys, target)
    t95_lin, _, overshoot_lin = _step_metrics(
        np.asarray(tl, float), np.asarray(yl) * target, target
    )
    print(
        f"{axis} {deg} deg step: t95 = {t95:.3f} s (linear model {t95_lin:.3f} s), "
        f"5% settling {t_settle:.3f} s, overshoot {100 * overshoot:.2f} % "
        f"(linear {100 * overshoot_lin:.2f} %)"
    )
    assert abs(t95 - t95_lin) <= 0.1 * t95_lin
    assert t_settle <= t95 + dt
    assert overshoot < 0.02
    assert abs(ys[-1] - target) < 1e-3 * target


def _gain_at(p: VehicleParams, omega: float, amp: float = math.radians(1.0)) -> float:
    """|roll / roll_cmd| for a 1 deg sinusoid at omega [rad/s], fitted over whole periods after
    a 1 s transient (command updated every 1 ms)."""
    a = Airframe(p, pos_ned_m=(0.0, 0.0, -100.0), ground_z_ned_m=None)
    dt = 0.001
    period = 2 * math.pi / omega
    n_skip = round(1.0 / dt)
    n_fit = round(max(2, math.ceil(1.0 / period)) * period / dt)
    ts, ys = [], []
    for k in range(n_skip + n_fit):
        t = k * dt
        cmd = AttitudeThrustCmd(_q_axis("roll", amp * math.sin(omega * t)), p.hover_thrust_norm)
        a.step(cmd, dt)
        if k >= n_skip:
            ts.append(t + dt)  # state at the end of the step
            ys.append(_roll(a.state.q_ned_frd))
    t_arr = np.array(ts)
    basis = np.column_stack((np.sin(omega * t_arr), np.cos(omega * t_arr), np.ones_like(t_arr)))
    coef, *_ = np.linalg.lstsq(basis, np.array(ys), rcond=None)
    return float(math.hypot(coef[0], coef[1]) / amp)


def _bandwidth(gain: object, lo: float, hi: float) -> float:
    """-3 dB frequency by bisection in log frequency (gain decreasing across [lo, hi])."""
    target = 10 ** (-3 / 20)
    for _ in range(14):
        mid = math.sqrt(lo * hi)
        if gain(mid) > target:  # type: ignore[operator]
            lo = mid
        else:
            hi = mid
    return math.sqrt(lo * hi)


@pytest.mark.parametrize(
    ("label", "overrides", "rel_tol", "bw_min"),
    [("linear-check", LINEAR_CHECK, 0.1, 10.0), ("defaults", {}, 0.2, 40.0)],
)
def test_roll_bandwidth_matches_linearised_loop(
    label: str, overrides: dict[str, float], rel_tol: float, bw_min: float
) -> None:
    """Measured -3 dB roll bandwidth near the linear model's (LINEAR_CHECK: ~32 rad/s within
    10 %; defaults: ~90 rad/s, within 20 % since 1 deg at that frequency already meets the
    torque limit) and far above the MPC's position loop (paper Sec IV: inner loop much faster)."""
    p = VehicleParams(**overrides)
    sys_lin = _linear_model(p, "roll")
    bw_lin = _bandwidth(lambda w: abs(signal.freqresp(sys_lin, [w])[1][0]), 1.0, 300.0)
    bw = _bandwidth(lambda w: _gain_at(p, w), 5.0, 200.0)
    print(
        f"{label}: roll attitude bandwidth (-3 dB): {bw:.1f} rad/s = {bw / (2 * math.pi):.2f} Hz "
        f"(linear model {bw_lin:.1f} rad/s; wn = {p.att_natural_freq_rad_s} rad/s)"
    )
    assert abs(bw - bw_lin) <= rel_tol * bw_lin
    assert bw > bw_min
