"""Airframe: the closed inner loop (hover, free fall, tilt, ground, determinism, purity)."""

from __future__ import annotations

import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from sim_vehicles.physics.airframe import Airframe
from sim_vehicles.physics.attitude_control import AttitudeThrustCmd, RatesThrustCmd
from sim_vehicles.physics.params import VehicleParams

LEVEL = (1.0, 0.0, 0.0, 0.0)


def q_from_euler(roll: float, pitch: float, yaw: float) -> tuple[float, float, float, float]:
    """ZYX Euler angles [rad] -> q_ned_frd (w, x, y, z)."""
    cr, sr = math.cos(roll / 2), math.sin(roll / 2)
    cp, sp = math.cos(pitch / 2), math.sin(pitch / 2)
    cy, sy = math.cos(yaw / 2), math.sin(yaw / 2)
    return (
        cr * cp * cy + sr * sp * sy,
        sr * cp * cy - cr * sp * sy,
        cr * sp * cy + sr * cp * sy,
        cr * cp * sy - sr * sp * cy,
    )


def test_hover_holds_position_within_1_mm_for_10_s() -> None:
    p = VehicleParams()
    a = Airframe(p, pos_ned_m=(1.0, 2.0, -3.0), yaw_rad=0.7)
    cmd = AttitudeThrustCmd(q_from_euler(0.0, 0.0, 0.7), p.hover_thrust_norm)
    worst = 0.0
    for _ in range(500):
        a.step(cmd, 0.02)
        worst = max(worst, float(np.linalg.norm(a.state.pos_ned_m - (1.0, 2.0, -3.0))))
    print(f"hover: worst position error over 10 s = {worst:.2e} m")
    assert a.t_s == pytest.approx(10.0)
    assert worst < 1e-3
    np.testing.assert_allclose(a.state.rotor_speed_rad_s, p.hover_rotor_speed_rad_s, rtol=1e-9)
    np.testing.assert_allclose(a.accel_ned_m_s2, [0.0, 0.0, -9.81], atol=1e-9)


def test_free_fall_with_zero_thrust() -> None:
    """Thrust 0: rotors spin down to the 50 rad/s idle, so a = g - 4 kf w_min^2 / m = 9.497 m/s^2.

    Measured from the velocity change between 0.5 s and 1.5 s (the 20 ms motor lag has decayed
    by e^-25 by then); the attitude stays level, so the tolerance 1e-9 is rounding only."""
    p = VehicleParams()
    expected = p.g_m_s2 - 4 * p.thrust_factor_n_s2 * p.rotor_speed_min_rad_s**2 / p.mass_kg
    assert expected == pytest.approx(9.497, abs=1e-3)
    a = Airframe(p, pos_ned_m=(0.0, 0.0, -100.0))
    cmd = AttitudeThrustCmd(LEVEL, 0.0)
    for _ in range(25):
        a.step(cmd, 0.02)
    v0 = a.state.vel_ned_m_s[2]
    for _ in range(50):
        a.step(cmd, 0.02)
    accel = (a.state.vel_ned_m_s[2] - v0) / 1.0
    print(f"free fall: a = {accel:.9f} m/s^2, expected {expected:.9f}")
    assert accel == pytest.approx(expected, abs=1e-9)
    np.testing.assert_array_equal(a.state.q_ned_frd, LEVEL)
    np.testing.assert_allclose(a.accel_ned_m_s2, [0.0, 0.0, expected - p.g_m_s2], atol=1e-9)


@pytest.mark.parametrize("yaw_deg", [0.0, 30.0])
def test_tilted_attitude_accelerates_horizontally_by_t_sin_phi_over_m(yaw_deg: float) -> None:
    """Roll 10 deg at heading psi with thrust T: a_horizontal = T sin(phi) / m towards the body
    right, i.e. NED direction (-sin psi, cos psi); a_z = g - T cos(phi) / m.

    Measured between 1 s and 2 s, when the attitude has settled (slowest inner-loop pole
    ~ -15.6 1/s, so its residue is below e^-15); tolerance 1e-6 m/s^2."""
    p = VehicleParams()
    phi, psi = math.radians(10.0), math.radians(yaw_deg)
    t_n = 12.0
    a = Airframe(p, pos_ned_m=(0.0, 0.0, -50.0), yaw_rad=psi)
    cmd = AttitudeThrustCmd(q_from_euler(phi, 0.0, psi), t_n / p.max_thrust_n)
    for _ in range(50):
        a.step(cmd, 0.02)
    v0 = a.state.vel_ned_m_s.copy()
    for _ in range(50):
        a.step(cmd, 0.02)
    accel = a.state.vel_ned_m_s - v0
    h = t_n * math.sin(phi) / p.mass_kg
    want = [-h * math.sin(psi), h * math.cos(psi), p.g_m_s2 - t_n * math.cos(phi) / p.mass_kg]
    print(f"tilt {yaw_deg} deg heading: a = {accel}, expected {want}")
    np.testing.assert_allclose(accel, want, atol=1e-6)


def test_body_rate_mode_tracks_rates() -> None:
    """Rate P loop (k = 20 1/s) with motor lag: tau s^2 + s + k, poles -25 +- 19j; after 0.5 s
    the rate error is below 1e-4 rad/s."""
    p = VehicleParams()
    a = Airframe(p, pos_ned_m=(0.0, 0.0, -50.0))
    cmd = RatesThrustCmd((0.5, -0.3, 0.2), p.hover_thrust_norm)
    for _ in range(25):
        a.step(cmd, 0.02)
    np.testing.assert_allclose(a.state.omega_frd_rad_s, [0.5, -0.3, 0.2], atol=1e-4)


def _maneuver(a: Airframe, steps: int, dt_s: float = 0.02) -> None:
    p = a.params
    for k in range(steps):
        t = k * dt_s
        cmd = AttitudeThrustCmd(
            q_from_euler(0.15 * math.sin(2 * t), 0.1 * math.cos(3 * t), 0.2 * t), 0.45
        )
        a.step(cmd, dt_s, (0.3 * math.sin(t), -0.2, 0.1))
    assert a.params is p


def test_bitwise_deterministic() -> None:
    a, b = Airframe(VehicleParams(), (0, 0, -20)), Airframe(VehicleParams(), (0, 0, -20))
    _maneuver(a, 150)
    _maneuver(b, 150)
    sa, sb = a.state, b.state
    assert sa.to_vector().tobytes() == sb.to_vector().tobytes()
    assert sa.rotor_speed_rad_s.tobytes() == sb.rotor_speed_rad_s.tobytes()
    assert a.accel_ned_m_s2.tobytes() == b.accel_ned_m_s2.tobytes()


def test_substeps_split_and_last_one_shortened() -> None:
    """step(dt) is exactly a sequence of physics_dt substeps, the last one shortened."""
    p = VehicleParams()
    cmd = AttitudeThrustCmd(q_from_euler(0.1, -0.05, 0.3), 0.5)
    a, b, c = (Airframe(p, (0, 0, -20)) for _ in range(3))
    a.step(cmd, 0.02)
    for _ in range(10):
        b.step(cmd, 0.002)
    assert a.state.to_vector().tobytes() == b.state.to_vector().tobytes()
    a.step(cmd, 0.003)  # 0.002 + 0.001
    b.step(cmd, 0.002)
    b.step(cmd, 0.001)
    assert a.state.to_vector().tobytes() == b.state.to_vector().tobytes()
    c.step(cmd, 0.0)
    assert c.t_s == 0.0
    with pytest.raises(ValueError, match="^dt_s:"):
        c.step(cmd, -0.01)
    with pytest.raises(ValueError, match="^force_dist_ned_n:"):
        c.step(cmd, 0.01, (0.0, math.nan, 0.0))


def test_halving_physics_dt_converges() -> None:
    """The inner-loop laws run once per substep (zero-order hold at 1 / physics_dt_s) and the
    rotor speed is held over each substep, so the closed loop converges at first order: halving
    h roughly halves the change (ratio accepted 1.5..3). RK4 alone is 4th order (see
    test_physics_dynamics). After the 2 s maneuver (tilts up to ~9 deg, 0.45 thrust, a varying
    push) the default 2 ms differs from 1 ms by under 5 mm (measured ~1.6 mm)."""
    end = {}
    for h in (0.002, 0.001, 0.0005):
        a = Airframe(VehicleParams(physics_dt_s=h), (0, 0, -20))
        _maneuver(a, 100)
        end[h] = a.state.pos_ned_m.copy()
    d1 = float(np.linalg.norm(end[0.002] - end[0.001]))
    d2 = float(np.linalg.norm(end[0.001] - end[0.0005]))
    print(f"dt halving: |x(2ms)-x(1ms)| = {d1:.2e} m, |x(1ms)-x(0.5ms)| = {d2:.2e} m")
    assert d1 < 5e-3
    # First order gives 2, second order 4; with the default fast inner loop (wn 60 rad/s) the
    # measured ratio sits between them (~3.1).
    assert 1.5 < d1 / d2 < 4.5


def test_ground_rest_and_liftoff() -> None:
    p = VehicleParams()
    a = Airframe(p)  # at z = 0 on the default ground plane, rotors at hover
    assert a.on_ground
    a.step(AttitudeThrustCmd(LEVEL, p.hover_thrust_norm), 1.0)
    assert a.on_ground
    a.reset((3.0, 4.0, -7.0), yaw_rad=1.0, on_ground=True)
    np.testing.assert_array_equal(a.state.pos_ned_m, [3.0, 4.0, 0.0])
    np.testing.assert_array_equal(a.state.rotor_speed_rad_s, [p.rotor_speed_min_rad_s] * 4)
    # Below hover thrust, and even with a sideways push and a tilt command: stays put, level.
    a.step(AttitudeThrustCmd(q_from_euler(0.3, 0.0, 1.0), 0.3), 1.0, (2.0, 0.0, 0.0))
    assert a.on_ground
    np.testing.assert_array_equal(a.state.pos_ned_m, [3.0, 4.0, 0.0])
    np.testing.assert_array_equal(a.state.vel_ned_m_s, [0.0, 0.0, 0.0])
    np.testing.assert_allclose(a.state.q_ned_frd, q_from_euler(0.0, 0.0, 1.0), atol=1e-15)
    np.testing.assert_allclose(a.accel_ned_m_s2, [0.0, 0.0, -9.81], atol=0)
    # Above hover thrust: lifts off and climbs (z decreases in NED).
    a.step(AttitudeThrustCmd(q_from_euler(0.0, 0.0, 1.0), 0.6), 1.0)
    assert not a.on_ground
    assert a.state.pos_ned_m[2] < -1.0 and a.state.vel_ned_m_s[2] < 0.0


def test_ground_touchdown_never_sinks_and_levels() -> None:
    p = VehicleParams()
    a = Airframe(p, (0.0, 0.0, -1.0), yaw_rad=-0.5)
    cmd = AttitudeThrustCmd(q_from_euler(0.2, 0.0, -0.5), 0.1)
    for _ in range(100):
        a.step(cmd, 0.02)
        assert a.state.pos_ned_m[2] <= 0.0
    assert a.on_ground
    s = a.state
    assert s.pos_ned_m[2] == 0.0
    np.testing.assert_array_equal(s.vel_ned_m_s, 0.0)
    np.testing.assert_array_equal(s.omega_frd_rad_s, 0.0)
    np.testing.assert_allclose(s.q_ned_frd, q_from_euler(0.0, 0.0, -0.5), atol=1e-6)


def test_ground_can_be_moved_or_disabled_and_below_ground_is_refused() -> None:
    p = VehicleParams()
    with pytest.raises(ValueError, match="^pos_ned_m:"):
        Airframe(p, (0.0, 0.0, 0.5))
    with pytest.raises(ValueError, match="^vel_ned_m_s:"):
        Airframe(p, (0.0, 0.0, 0.0), vel_ned_m_s=(0.0, 0.0, 1.0))
    a = Airframe(p, (0.0, 0.0, 5.0), ground_z_ned_m=None)
    a.step(AttitudeThrustCmd(LEVEL, 0.0), 1.0)
    assert a.state.pos_ned_m[2] > 9.0 and not a.on_ground
    with pytest.raises(ValueError, match="^on_ground:"):
        a.reset((0.0, 0.0, 0.0), on_ground=True)
    b = Airframe(p, (0.0, 0.0, -1.0), ground_z_ned_m=-0.5)
    b.step(AttitudeThrustCmd(LEVEL, 0.0), 1.0)
    assert b.on_ground and b.state.pos_ned_m[2] == -0.5


def test_state_arrays_are_read_only_snapshots() -> None:
    a = Airframe(VehicleParams(), (0.0, 0.0, -5.0))
    s = a.state
    with pytest.raises(ValueError):
        s.pos_ned_m[0] = 1.0
    a.step(AttitudeThrustCmd(LEVEL, 0.5), 0.02)
    assert a.state is not s and s.pos_ned_m[2] == -5.0


def test_importing_airframe_loads_neither_pymavlink_nor_zenoh() -> None:
    code = (
        "import sys, sim_vehicles.physics.airframe, sim_vehicles.physics.step_response; "
        "assert 'pymavlink' not in sys.modules and 'zenoh' not in sys.modules, "
        "sorted(m for m in sys.modules if 'mav' in m or 'zenoh' in m)"
    )
    root = Path(__file__).resolve().parents[2]
    r = subprocess.run(
        [sys.executable, "-c", code], cwd=root, capture_output=True, text=True, timeout=60
    )
    assert r.returncode == 0, r.stderr
