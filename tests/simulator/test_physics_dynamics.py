"""Rigid-body dynamics: rotor forces, derivative, RK4 order, conservation laws."""

from __future__ import annotations

import math

import numpy as np
import pytest
from numpy.typing import NDArray

from sim_vehicles.physics.dynamics import (
    STATE_SIZE,
    RigidBodyState,
    rigid_body_derivative,
    rk4_step,
    rotor_forces_torques,
)
from sim_vehicles.physics.params import VehicleParams


def _rot(q: NDArray[np.float64]) -> NDArray[np.float64]:
    """R(q) for q = (w, x, y, z): v_ned = R v_frd (independent textbook formula)."""
    w, x, y, z = q / np.linalg.norm(q)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )


def _state(
    q: tuple[float, ...] = (1.0, 0.0, 0.0, 0.0), omega: tuple[float, ...] = (0.0,) * 3
) -> NDArray[np.float64]:
    x = np.zeros(STATE_SIZE)
    x[6:10] = q
    x[10:13] = omega
    return x


@pytest.mark.parametrize("frame", ["quad_x", "quad_plus"])
def test_rotor_forces_equal_speeds_give_pure_thrust(frame: str) -> None:
    p = VehicleParams(frame=frame)  # type: ignore[arg-type]
    t, tau = rotor_forces_torques(p, [300.0] * 4)
    assert t == pytest.approx(4 * 3.13e-5 * 300.0**2, rel=1e-14)
    np.testing.assert_allclose(tau, 0.0, atol=1e-15)


def test_rotor_torque_signs_quad_x_px4_numbering() -> None:
    """Motors 1 FR CCW, 2 RL CCW, 3 FL CW, 4 RR CW (PX4). FRD: +roll = right side down."""
    p = VehicleParams()
    kf, kd, arm = p.thrust_factor_n_s2, p.torque_factor_n_m_s2, p.arm_length_m
    d = arm / math.sqrt(2)
    base, fast = 200.0, 300.0
    df = kf * (fast**2 - base**2)
    # Left rotors (2, 3) faster -> positive roll torque.
    _, tau = rotor_forces_torques(p, [base, fast, fast, base])
    np.testing.assert_allclose(tau, [2 * d * df, 0.0, 0.0], atol=1e-12)
    # Front rotors (1, 3) faster -> nose up = positive pitch.
    _, tau = rotor_forces_torques(p, [fast, base, fast, base])
    np.testing.assert_allclose(tau, [0.0, 2 * d * df, 0.0], atol=1e-12)
    # CCW rotors (1, 2) faster -> their reaction turns the body clockwise from above = +yaw.
    _, tau = rotor_forces_torques(p, [fast, fast, base, base])
    np.testing.assert_allclose(tau, [0.0, 0.0, 2 * kd * (fast**2 - base**2)], atol=1e-12)


def test_rotor_torque_signs_quad_plus() -> None:
    p = VehicleParams(frame="quad_plus")
    kf, kd, arm = p.thrust_factor_n_s2, p.torque_factor_n_m_s2, p.arm_length_m
    _, tau = rotor_forces_torques(p, [200.0, 300.0, 250.0, 250.0])  # left (2) faster
    yaw = kd * (200.0**2 + 300.0**2 - 2 * 250.0**2)  # 1 and 2 are the CCW pair
    np.testing.assert_allclose(tau, [arm * kf * (300.0**2 - 200.0**2), 0.0, yaw], atol=1e-12)
    _, tau = rotor_forces_torques(p, [250.0, 250.0, 300.0, 200.0])  # front (3) faster
    np.testing.assert_allclose(tau[1], arm * kf * (300.0**2 - 200.0**2), rtol=1e-12)


def test_derivative_hover_is_zero_and_zero_thrust_is_free_fall() -> None:
    p = VehicleParams()
    w_h = p.hover_rotor_speed_rad_s
    np.testing.assert_allclose(rigid_body_derivative(p, _state(), [w_h] * 4), 0.0, atol=1e-12)
    d = rigid_body_derivative(p, _state(), [0.0] * 4)
    np.testing.assert_allclose(d[3:6], [0.0, 0.0, 9.81], atol=1e-15)


def test_derivative_thrust_direction_follows_attitude() -> None:
    """Thrust acts along -z_body: acceleration = R(q) (0, 0, -T/m) + g e_z + F/m - c v/m."""
    p = VehicleParams(linear_drag_n_s_m=0.3, mass_kg=1.2)
    rng = np.random.default_rng(1)
    for _ in range(20):
        q = rng.normal(size=4)
        q /= np.linalg.norm(q)
        x = _state(tuple(q), tuple(rng.normal(size=3)))
        x[3:6] = rng.normal(size=3)
        w = rng.uniform(100, 400, size=4)
        f = rng.normal(size=3)
        t, _ = rotor_forces_torques(p, w)
        want = _rot(q) @ [0, 0, -t / p.mass_kg] + [0, 0, 9.81] + f / 1.2 - 0.3 * x[3:6] / 1.2
        np.testing.assert_allclose(rigid_body_derivative(p, x, w, f)[3:6], want, atol=1e-12)


def test_quaternion_derivative_matches_body_rate() -> None:
    """q_dot from the derivative rotates R like dR/dt = R [omega]x (body rates)."""
    p = VehicleParams()
    q = np.array([0.9, 0.1, -0.3, 0.2])
    q /= np.linalg.norm(q)
    om = np.array([0.4, -1.1, 0.7])
    d = rigid_body_derivative(p, _state(tuple(q), tuple(om)), [0.0] * 4)
    eps = 1e-7
    r_dot = (_rot(q + eps * d[6:10]) - _rot(q - eps * d[6:10])) / (2 * eps)
    skew = np.array([[0, -om[2], om[1]], [om[2], 0, -om[0]], [-om[1], om[0], 0]])
    np.testing.assert_allclose(r_dot, _rot(q) @ skew, atol=1e-7)


def _integrate(
    p: VehicleParams, x0: NDArray[np.float64], w: list[float], t_end: float, h: float
) -> NDArray[np.float64]:
    x = x0.copy()
    for _ in range(round(t_end / h)):
        x = rk4_step(p, x, w, (0.3, -0.2, 0.1), h)
    return x


def test_rk4_is_fourth_order() -> None:
    """Tumbling body with thrust, torques and a force: halving h divides the error by ~16.

    Reference with h/8; errors at h and h/2 after 1 s; expected ratio 2^4 = 16, accepted 12..20."""
    p = VehicleParams(inertia_kg_m2=(1.0e-2, 2.0e-2, 3.0e-2))
    x0 = _state((1.0, 0.0, 0.0, 0.0), (2.0, -1.0, 3.0))
    x0[3:6] = (1.0, 0.5, -0.5)
    w = [320.0, 250.0, 300.0, 270.0]
    h = 0.02
    ref = _integrate(p, x0, w, 1.0, h / 8)
    e1 = np.linalg.norm(_integrate(p, x0, w, 1.0, h) - ref)
    e2 = np.linalg.norm(_integrate(p, x0, w, 1.0, h / 2) - ref)
    print(f"RK4 error h={h}: {e1:.3e}, h/2: {e2:.3e}, ratio {e1 / e2:.1f}")
    assert e1 < 1e-4
    assert 12.0 < e1 / e2 < 20.0


def test_torque_free_body_conserves_angular_momentum_and_energy() -> None:
    """Spin near the intermediate axis (unstable: the body flips, so omega x I omega matters).

    World-frame angular momentum R(q) I omega and kinetic energy must stay constant; with RK4 at
    h = 2 ms over 5 s the drift is below 1e-6 relative (a missing or wrong gyroscopic term
    changes L by order 1)."""
    inertia = np.array([1.0e-2, 2.0e-2, 3.0e-2])
    p = VehicleParams(inertia_kg_m2=(1.0e-2, 2.0e-2, 3.0e-2))
    x = _state((1.0, 0.0, 0.0, 0.0), (0.05, 6.0, 0.05))
    w0 = VehicleParams().hover_rotor_speed_rad_s  # equal speeds: thrust but no torque
    l0 = _rot(x[6:10]) @ (inertia * x[10:13])
    e0 = 0.5 * float(np.sum(inertia * x[10:13] ** 2))
    min_wy = math.inf
    for _ in range(2500):
        x = rk4_step(p, x, [w0] * 4, (0.0, 0.0, 0.0), 0.002)
        min_wy = min(min_wy, x[11])
    l1 = _rot(x[6:10]) @ (inertia * x[10:13])
    e1 = 0.5 * float(np.sum(inertia * x[10:13] ** 2))
    assert min_wy < -5.0, "the intermediate-axis spin should have flipped"
    assert np.linalg.norm(l1 - l0) / np.linalg.norm(l0) < 1e-6
    assert abs(e1 - e0) / e0 < 1e-6
    assert abs(np.linalg.norm(x[6:10]) - 1.0) < 1e-14


def test_state_vector_round_trip() -> None:
    x = np.arange(13, dtype=float)
    s = RigidBodyState.from_vector(x, [1.0, 2.0, 3.0, 4.0])
    np.testing.assert_array_equal(s.to_vector(), x)
    np.testing.assert_array_equal(s.q_ned_frd, [6.0, 7.0, 8.0, 9.0])
    with pytest.raises(ValueError, match="state_vector"):
        rigid_body_derivative(VehicleParams(), np.zeros(12), [0.0] * 4)
    with pytest.raises(ValueError, match="dt_s"):
        rk4_step(VehicleParams(), x, [0.0] * 4, (0, 0, 0), 0.0)


def test_unrolled_rk4_equals_textbook_rk4_of_the_derivative() -> None:
    """rk4_step (written out on floats for speed) equals RK4 built from rigid_body_derivative,
    to rounding (1e-12), over random states, rotor speeds, forces and drag."""
    p = VehicleParams(linear_drag_n_s_m=0.2, inertia_kg_m2=(1e-2, 2e-2, 3e-2))
    rng = np.random.default_rng(3)
    for _ in range(100):
        x = rng.normal(size=13)
        x[6:10] /= np.linalg.norm(x[6:10])
        w = rng.uniform(50.0, 450.0, size=4)
        f = rng.normal(size=3)
        h = 0.01

        def d(y: NDArray[np.float64]) -> NDArray[np.float64]:
            return rigid_body_derivative(p, y, w, f)  # noqa: B023

        k1 = d(x)
        k2 = d(x + h / 2 * k1)
        k3 = d(x + h / 2 * k2)
        k4 = d(x + h * k3)
        want = x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        want[6:10] /= np.linalg.norm(want[6:10])
        np.testing.assert_allclose(rk4_step(p, x, w, f, h), want, rtol=0, atol=1e-12)
