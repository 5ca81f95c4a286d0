"""Step responses of a profile's closed inner loop: the figures of docs/vehicle_profiles.md.

A vehicle hovering level at heading 0 gets, at t = 0, an attitude setpoint rolled by
``step_deg`` (thrust raised by 1 / cos so that it keeps its height), or a collective thrust
step; the response is sampled at every physics substep. Pure: standard library + sim_vehicles.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

from sim_vehicles.physics.airframe import Airframe
from sim_vehicles.physics.attitude_control import AttitudeThrustCmd
from sim_vehicles.physics.fleet import profile_airframe
from sim_vehicles.physics.inner_loop_px4 import Px4InnerLoop
from sim_vehicles.physics.params import VehicleParams
from sim_vehicles.physics.profiles import get_profile


@dataclass(frozen=True)
class StepFigures:
    """Figures of one step response ``y(t)`` towards ``y_ref`` (y(0) = 0)."""

    delay_s: float
    """Time to 10 % of the step [s]."""
    rise_63_s: float
    """Time to 63.2 % [s] (a first-order lag's time constant)."""
    mean_lag_s: float
    """First moment: integral of (1 - y / y_ref) dt over the window [s] (a first-order lag's tau
    plus any pure delay; for a P attitude loop around a rate loop of unit DC gain, 1 / P)."""
    overshoot_pct: float
    """(max y / y_ref - 1) * 100, >= 0."""
    peak_rate_deg_s: float
    """Largest |roll rate| during the response [deg/s] (0 for thrust steps)."""


def roll_deg(q: tuple[float, float, float, float]) -> float:
    """Roll angle [deg] of a (w, x, y, z) NED/FRD quaternion."""
    w, x, y, z = q
    return math.degrees(math.atan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y)))


def figures(samples: list[float], y_ref: float, dt_s: float, rates: list[float]) -> StepFigures:
    """StepFigures of ``samples`` (y at t = (k + 1) dt_s, k = 0, 1, ...)."""

    def first(frac: float) -> float:
        k = next((k for k, y in enumerate(samples) if y >= frac * y_ref), None)
        return math.nan if k is None else (k + 1) * dt_s

    # trapezoid from y(0) = 0: samples[k] sits at (k + 1) dt
    err = [1.0] + [1.0 - y / y_ref for y in samples]
    lag = sum(0.5 * (a + b) for a, b in zip(err[:-1], err[1:], strict=True)) * dt_s
    peak = max(samples) / y_ref - 1.0
    peak_rate = max((abs(r) for r in rates), default=0.0)
    return StepFigures(first(0.1), first(0.632), lag, max(0.0, 100.0 * peak), peak_rate)


def _airframe(profile: str, params: VehicleParams | None) -> Airframe:
    """The profile's airframe hovering; the responses are the control law's, so the px4
    profile's estimator tilt error (px4_estimator) is off."""
    p = get_profile(profile).airframe if params is None else params
    a = profile_airframe(profile, p, (0.0, 0.0, -10.0), 0.0, ground_z_ned_m=None)
    if isinstance(a.inner_loop, Px4InnerLoop):
        a.inner_loop.gains = dataclasses.replace(
            a.inner_loop.gains,
            ekf_tilt_bias_n_m_s2=0.0, ekf_tilt_bias_e_m_s2=0.0, ekf_tilt_wander_m_s2=0.0,
            ekf_tilt_offset_sd_m_s2=0.0,
        )  # fmt: skip
    return a


SETPOINT_PERIOD_S = 0.02
"""The setpoint stream's period (the agent's 50 Hz)."""


def attitude_step(
    profile: str,
    step_deg: float = 5.0,
    window_s: float = 2.0,
    params: VehicleParams | None = None,
    airframe: Airframe | None = None,
) -> StepFigures:
    """Roll step of ``step_deg`` from level hover, the setpoint re-sent every 20 ms from t = 0
    (as the agent streams it); y = roll [deg], sampled every physics substep."""
    a = airframe if airframe is not None else _airframe(profile, params)
    h = a.params.physics_dt_s
    half = math.radians(step_deg) / 2.0
    thrust = min(1.0, a.params.hover_thrust_norm / math.cos(2.0 * half))
    cmd = AttitudeThrustCmd((math.cos(half), math.sin(half), 0.0, 0.0), thrust)
    ys: list[float] = []
    rates: list[float] = []
    every = max(1, round(SETPOINT_PERIOD_S / h))
    for k in range(round(window_s / h)):
        a.step(cmd, h, new_setpoint=k % every == 0)
        s = a.state
        q = s.q_ned_frd
        ys.append(roll_deg((float(q[0]), float(q[1]), float(q[2]), float(q[3]))))
        rates.append(math.degrees(float(s.omega_frd_rad_s[0])))
    return figures(ys, step_deg, h, rates)


def thrust_step(
    profile: str,
    step_norm: float = 0.05,
    window_s: float = 1.0,
    params: VehicleParams | None = None,
) -> StepFigures:
    """Collective thrust step of ``step_norm`` (of max thrust) from hover, level; y = the rotors'
    thrust change over the mass [m/s^2] (drag excluded) against step_norm * max_thrust / m."""
    a = _airframe(profile, params)
    h = a.params.physics_dt_s
    p = a.params
    cmd = AttitudeThrustCmd((1.0, 0.0, 0.0, 0.0), p.hover_thrust_norm + step_norm)
    y_ref = step_norm * p.max_thrust_n / p.mass_kg
    ys: list[float] = []
    for _ in range(round(window_s / h)):
        a.step(cmd, h)
        w2 = sum(float(w) ** 2 for w in a.state.rotor_speed_rad_s)
        ys.append(
            p.thrust_factor_n_s2 * w2 / p.mass_kg - p.hover_thrust_norm * p.max_thrust_n / p.mass_kg
        )
    return figures(ys, y_ref, h, [])
