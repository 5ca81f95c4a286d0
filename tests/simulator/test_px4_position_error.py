"""The px4 profile's EKF2 position error (sim_vehicles/physics/px4_estimator.PositionError): its
statistics against the model's closed form, its rate as the reported velocity's error, and where
it reaches the reported state (the px4 profile only; every other vehicle reports the truth)."""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from sim_vehicles.physics.attitude_control import AttitudeThrustCmd
from sim_vehicles.physics.fleet import profile_airframe
from sim_vehicles.physics.inner_loops import Px4InnerLoop
from sim_vehicles.physics.profiles import Px4Gains, get_profile
from sim_vehicles.physics.px4_estimator import PositionError

H_S = 0.02


def _series(steps: int, sd: float, tw: float, tn: float, noise: float) -> np.ndarray:
    err = PositionError(seed=7)
    out = np.empty((steps, 2))
    for k in range(steps):
        err.step(H_S, sd, tw, tn, noise)
        out[k] = err.n_e_m()
    return out


def test_stationary_std_is_the_models_closed_form() -> None:
    """dn/dt = w - n / T_n with w Gauss-Markov (sd, T_w): Var n = sd^2 T_w T_n^2 / (T_w + T_n).
    Over L = 4000 s, with the series' correlation time T_n + T_w at most, a std estimate has
    N_eff >= L / (2 (T_w + T_n)) independent samples and a relative error of 1 / sqrt(2 N_eff)
    (3.5 % here, per axis): pooled over both axes, 4 of those (10 %) bound it."""
    g = Px4Gains()
    sd, tw, tn = g.ekf_pos_vel_sd_m_s, g.ekf_pos_vel_time_s, g.ekf_pos_time_s
    warm = int(10 * (tw + tn) / H_S)
    n = _series(warm + int(4000 / H_S), sd, tw, tn, 0.0)[warm:]
    want = sd * math.sqrt(tw * tn * tn / (tw + tn))
    n_eff = 4000 / (2 * (tw + tn))
    tol = 4 * (1 / math.sqrt(2 * n_eff)) / math.sqrt(2)
    got = math.sqrt(float(np.mean(n * n)))
    assert abs(got / want - 1) < tol, (got, want, tol)


def test_white_floor_adds_a_fresh_draw_per_step() -> None:
    """With the Gauss-Markov part off only the floor is left: independent per step, std =
    noise (10 000 draws per axis: relative error 0.7 %, 4 of it bound it)."""
    n = _series(10_000, 0.0, 1.0, 1.0, 0.0004)
    assert abs(float(n.std()) / 0.0004 - 1) < 4 * 0.0071
    assert abs(float(np.corrcoef(n[1:, 0], n[:-1, 0])[0, 1])) < 4 / math.sqrt(10_000)


def test_reported_velocity_error_is_the_positions_rate() -> None:
    """n(k+1) - n(k) = h dn/dt(k) to O(h / T_n) of the step (w held over it): within 3 %."""
    err = PositionError(seed=3)
    err.step(H_S, 0.11, 2.5, 2.4, 0.0)
    for _ in range(500):
        n0, rate_h = np.array(err.n_e_m()), np.array(err.rate_n_e_m_s()) * H_S
        err.step(H_S, 0.11, 2.5, 2.4, 0.0)
        assert np.allclose(np.array(err.n_e_m()) - n0, rate_h, rtol=0.03, atol=1e-9)


def test_reported_state_carries_the_error_on_px4_only() -> None:
    cmd = AttitudeThrustCmd((1.0, 0.0, 0.0, 0.0), get_profile("px4").airframe.hover_thrust_norm)
    px4 = profile_airframe("px4", get_profile("px4").airframe, (0, 0, -10), ground_z_ned_m=None)
    ideal = profile_airframe("ideal", get_profile("ideal").airframe, (0, 0, -10),
                             ground_z_ned_m=None)  # fmt: skip
    for _ in range(200):
        px4.step(cmd, H_S)
        ideal.step(cmd, H_S)
    assert ideal.reported_pos_vel_ned == ideal.pos_vel_ned  # the truth, bit for bit
    assert isinstance(px4.inner_loop, Px4InnerLoop)
    (n, e), (vn, ve) = (
        px4.inner_loop.position_error.n_e_m(),
        px4.inner_loop.position_error.rate_n_e_m_s(),
    )
    t, r = px4.pos_vel_ned, px4.reported_pos_vel_ned
    assert (n, e) != (0.0, 0.0)
    assert r == (t[0] + n, t[1] + e, t[2], t[3] + vn, t[4] + ve, t[5])
    # off: the truth again
    quiet = profile_airframe("px4", get_profile("px4").airframe, (0, 0, -10), ground_z_ned_m=None)
    assert isinstance(quiet.inner_loop, Px4InnerLoop)
    quiet.inner_loop.gains = dataclasses.replace(
        quiet.inner_loop.gains, ekf_pos_vel_sd_m_s=0.0, ekf_pos_noise_m=0.0
    )
    for _ in range(50):
        quiet.step(cmd, H_S)
    assert quiet.reported_pos_vel_ned == quiet.pos_vel_ned
