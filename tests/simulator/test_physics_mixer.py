"""Mixer and control laws: allocation round trips, saturation, yaw de-prioritisation."""

from __future__ import annotations

import math

import numpy as np
import pytest

from sim_vehicles.physics.attitude_control import (
    AttitudeThrustCmd,
    RatesThrustCmd,
    attitude_pd_torque,
    mix,
    rate_p_torque,
)
from sim_vehicles.physics.dynamics import RigidBodyState, rotor_forces_torques
from sim_vehicles.physics.params import VehicleParams

FRAMES = ["quad_x", "quad_plus"]


def _p(frame: str) -> VehicleParams:
    return VehicleParams(frame=frame)  # type: ignore[arg-type]


@pytest.mark.parametrize("frame", FRAMES)
def test_allocation_round_trip(frame: str) -> None:
    """thrust, torques -> speeds -> thrust, torques, for feasible demands: exact to 1e-12."""
    p = _p(frame)
    rng = np.random.default_rng(7)
    for _ in range(200):
        t = rng.uniform(6.0, 16.0)
        tau = rng.uniform(-1, 1, size=3) * (0.1, 0.1, 0.02)
        w = mix(p, t, tau)
        assert np.all((w > p.rotor_speed_min_rad_s) & (w < p.rotor_speed_max_rad_s))
        t2, tau2 = rotor_forces_torques(p, w)
        assert t2 == pytest.approx(t, abs=1e-12)
        np.testing.assert_allclose(tau2, tau, atol=1e-12)


@pytest.mark.parametrize("frame", FRAMES)
def test_saturation_clips_to_speed_limits(frame: str) -> None:
    p = _p(frame)
    # rtol 1e-12: the collective shift of the mixer rounds at ~1e-14 relative.
    np.testing.assert_allclose(mix(p, 1e3, (0, 0, 0)), [p.rotor_speed_max_rad_s] * 4, rtol=1e-12)
    np.testing.assert_allclose(mix(p, 0.0, (0, 0, 0)), [p.rotor_speed_min_rad_s] * 4, rtol=1e-12)
    np.testing.assert_allclose(mix(p, -5.0, (0, 0, 0)), [p.rotor_speed_min_rad_s] * 4, rtol=1e-12)
    w = mix(p, 10.0, (50.0, -50.0, 5.0))  # absurd torques
    assert np.all((w >= p.rotor_speed_min_rad_s) & (w <= p.rotor_speed_max_rad_s))


@pytest.mark.parametrize("frame", FRAMES)
def test_yaw_gives_way_to_roll_pitch(frame: str) -> None:
    """Roll/pitch feasible, yaw far beyond authority: roll/pitch and thrust kept exactly,
    yaw reduced to what fits but with the demanded sign."""
    p = _p(frame)
    t, tau = p.mass_kg * p.g_m_s2, np.array([0.4, -0.3, 5.0])
    w = mix(p, t, tau)
    t2, tau2 = rotor_forces_torques(p, w)
    assert t2 == pytest.approx(t, abs=1e-9)
    np.testing.assert_allclose(tau2[:2], tau[:2], atol=1e-9)
    assert 0.0 < tau2[2] < tau[2]
    assert np.max(w) == pytest.approx(p.rotor_speed_max_rad_s) or np.min(w) == pytest.approx(
        p.rotor_speed_min_rad_s
    )


def test_thrust_is_reduced_never_raised_for_roll() -> None:
    """PX4 airmode-off priorities. Near full thrust a roll demand is met by reducing thrust;
    near idle thrust is kept and the roll torque is cut to what fits (zero at idle)."""
    p = VehicleParams()
    t2, tau2 = rotor_forces_torques(p, mix(p, 25.0, (0.5, 0.0, 0.0)))
    np.testing.assert_allclose(tau2, [0.5, 0.0, 0.0], atol=1e-12)
    assert t2 < 25.0
    t2, tau2 = rotor_forces_torques(p, mix(p, 1.0, (0.5, 0.2, 0.0)))
    assert t2 == pytest.approx(1.0, abs=1e-12)
    assert 0.0 < tau2[0] < 0.5 and tau2[1] / tau2[0] == pytest.approx(0.4, rel=1e-9)
    t2, tau2 = rotor_forces_torques(p, mix(p, 0.0, (0.5, 0.2, 0.1)))
    assert t2 == pytest.approx(p.min_thrust_n, rel=1e-12)
    np.testing.assert_allclose(tau2, 0.0, atol=1e-12)
    # Demands beyond the whole range: direction kept, thrust not above the command.
    t2, tau2 = rotor_forces_torques(p, mix(p, 12.0, (5.0, -5.0, 0.0)))
    assert t2 <= 12.0 + 1e-12 and tau2[0] == pytest.approx(-tau2[1], rel=1e-9) and tau2[0] > 0.5


def _state(q: tuple[float, ...], omega: tuple[float, ...]) -> RigidBodyState:
    return RigidBodyState.from_vector([0.0] * 6 + list(q) + list(omega), [0.0] * 4)


def test_attitude_pd_small_angle_is_inertia_times_pd() -> None:
    """Level, at rest, 1 mrad roll error: torque = Ixx wn^2 * 1e-3 (to 1e-6 relative)."""
    p = VehicleParams()
    a = 1e-3
    tau = attitude_pd_torque(
        p, _state((1, 0, 0, 0), (0, 0, 0)), (math.cos(a / 2), math.sin(a / 2), 0, 0)
    )
    assert tau[0] == pytest.approx(1.71e-2 * p.att_natural_freq_rad_s**2 * a, rel=1e-6)
    assert tau[1] == pytest.approx(0.0, abs=1e-15) and tau[2] == pytest.approx(0.0, abs=1e-15)
    # Yaw uses its own gains; rates add damping plus the gyroscopic feed-forward.
    tau = attitude_pd_torque(
        p, _state((1, 0, 0, 0), (0.1, 0.2, 0.3)), (math.cos(a / 2), 0, 0, math.sin(a / 2))
    )
    ixx, iyy, izz = p.inertia_kg_m2
    assert tau[2] == pytest.approx(
        izz * (64.0 * a - 2 * 0.9 * 8.0 * 0.3) + (iyy - ixx) * 0.02, rel=1e-6
    )
    wn, zeta = p.att_natural_freq_rad_s, p.att_damping
    assert tau[0] == pytest.approx(ixx * (-2 * zeta * wn * 0.1) + (izz - iyy) * 0.06, rel=1e-6)


def test_attitude_error_takes_the_short_way() -> None:
    """q and -q are the same attitude: torque identical."""
    p = VehicleParams()
    s = _state((0.8, 0.6, 0.0, 0.0), (0, 0, 0))
    t1 = attitude_pd_torque(p, s, (1, 0, 0, 0))
    t2 = attitude_pd_torque(p, s, (-1, 0, 0, 0))
    np.testing.assert_allclose(t1, t2, atol=1e-15)
    assert t1[0] < 0.0


def test_rate_p_torque() -> None:
    p = VehicleParams()
    tau = rate_p_torque(p, _state((1, 0, 0, 0), (0, 0, 0)), (1.0, -0.5, 0.2))
    np.testing.assert_allclose(tau, np.array(p.inertia_kg_m2) * 20.0 * [1.0, -0.5, 0.2], rtol=1e-14)


def test_command_validation() -> None:
    cmd = AttitudeThrustCmd((1.0005, 0.0, 0.0, 0.0), 0.5)  # within ArduCopter's 1e-3
    assert cmd.q_ned_frd == (1.0, 0.0, 0.0, 0.0)
    with pytest.raises(ValueError, match="^q_ned_frd:"):
        AttitudeThrustCmd((1.01, 0.0, 0.0, 0.0), 0.5)
    with pytest.raises(ValueError, match="^q_ned_frd:"):
        AttitudeThrustCmd((math.nan, 0.0, 0.0, 0.0), 0.5)
    with pytest.raises(ValueError, match="^thrust_norm:"):
        AttitudeThrustCmd((1.0, 0.0, 0.0, 0.0), 1.1)
    with pytest.raises(ValueError, match="^thrust_norm:"):
        RatesThrustCmd((0.0, 0.0, 0.0), -0.1)
    with pytest.raises(ValueError, match="^rates_frd_rad_s:"):
        RatesThrustCmd((0.0, math.inf, 0.0), 0.5)
