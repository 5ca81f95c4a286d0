"""Thrust and attitude from the MPC's input, eqs (2), (36)-(38), and the frame conventions."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from mavformation.core.frames import (
    dcm_to_quat,
    enu_to_ned,
    max_thrust_from_hover,
    ned_to_enu,
    normalized_thrust,
    q_enu_flu_from_q_ned_frd,
    q_ned_frd_from_q_enu_flu,
    quat_mul,
    quat_to_dcm,
)
from mavformation.core.thrust import (
    attitude_from_input,
    axis_angle_dcm,
    input_from_attitude,
    saturate_input,
    thrust_vector_n,
)

G = 9.81
MASS = 1.0  # Source: paper Table I, m = 1 kg
PHI_MAX = math.radians(10.0)
F_MIN, F_MAX = 2.0, 20.0
T_NED_ENU = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])
T_FLU_FRD = np.diag([1.0, -1.0, -1.0])

# Round-off bound for the rotation algebra below: O(10) products of unit-sized numbers.
ROT_TOL = 1e-12


def _rz(psi: float) -> np.ndarray:
    c, s = math.cos(psi), math.sin(psi)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def _u_in_cone(tilt: float, az: float, mag: float) -> np.ndarray:
    f = mag * np.array(
        [math.sin(tilt) * math.cos(az), math.sin(tilt) * math.sin(az), math.cos(tilt)]
    )
    return f / MASS - np.array([0.0, 0.0, G])


# Tilts in (0, 1e-3) rad, where acos loses precision, are test_round_trip_at_tiny_tilt's.
_tilt = st.one_of(st.just(0.0), st.floats(1e-3, PHI_MAX))
_az = st.floats(-math.pi, math.pi)
_mag = st.floats(F_MIN, F_MAX)
_heading = st.floats(-math.pi, math.pi)


def _quats() -> st.SearchStrategy[np.ndarray]:
    comp = st.floats(-1.0, 1.0)
    return (
        st.tuples(comp, comp, comp, comp)
        .filter(lambda q: sum(c * c for c in q) > 1e-3)
        .map(lambda q: np.array(q) / np.linalg.norm(q))
    )


# ------------------------------------------------------------------------------ (36), (37), (2)


def test_thrust_vector_and_magnitude_eqs_36_37() -> None:
    u = np.array([0.3, -0.4, 1.2])
    m = 1.5
    f = thrust_vector_n(u, m, G)
    # Source: paper eq (36): f = m [ux, uy, uz + g]
    np.testing.assert_array_equal(f, [m * 0.3, m * -0.4, m * (1.2 + G)])
    # Source: paper eq (37): |f| = m sqrt(ux^2 + uy^2 + (uz + g)^2)
    att = attitude_from_input(u, m, G)
    assert att.thrust_n == pytest.approx(m * math.sqrt(0.09 + 0.16 + (1.2 + G) ** 2), rel=1e-15)
    # Source: paper eq (2): phi = acos(fz / |f|)
    assert att.tilt_rad == pytest.approx(math.acos(f[2] / np.linalg.norm(f)), rel=1e-14)


def test_hover_is_level_with_mg_thrust() -> None:
    att = attitude_from_input(np.zeros(3), MASS, G)
    assert att.thrust_n == pytest.approx(MASS * G)
    assert att.tilt_rad == 0.0
    np.testing.assert_array_equal(att.axis_enu, [1.0, 0.0, 0.0])  # convention when f is vertical
    np.testing.assert_allclose(att.R_enu_flu, np.eye(3), atol=ROT_TOL)
    np.testing.assert_allclose(att.q_enu_flu, [1.0, 0.0, 0.0, 0.0], atol=ROT_TOL)


def test_zero_thrust_has_no_attitude() -> None:
    with pytest.raises(ValueError, match="thrust vector is zero"):
        attitude_from_input([0.0, 0.0, -G], MASS, G)


@settings(max_examples=200, deadline=None)
@given(
    tilt=st.one_of(st.just(0.0), st.floats(1e-3, math.radians(80.0))),
    az=_az,
    mag=_mag,
    heading=_heading,
)
def test_attitude_command_eq_38(tilt: float, az: float, mag: float, heading: float) -> None:
    u = _u_in_cone(tilt, az, mag)
    f = thrust_vector_n(u, MASS, G)
    att = attitude_from_input(u, MASS, G, heading)
    # tilt (2) and |f| (37); 1e-12 rad: acos at tilts >= 1e-3 rad (below: the tiny-tilt test)
    assert att.thrust_n == pytest.approx(np.linalg.norm(f), rel=1e-14)
    assert att.tilt_rad == pytest.approx(tilt, abs=1e-12)
    # Source: paper eq (38): e = Z x f_xy / |Z x f_xy|, a unit axis orthogonal to Z and f_xy
    e = att.axis_enu
    assert np.linalg.norm(e) == pytest.approx(1.0, abs=ROT_TOL)
    assert e[2] == 0.0
    if math.hypot(f[0], f[1]) > 1e-9:
        assert abs(e @ np.array([f[0], f[1], 0.0])) <= 1e-9 * np.linalg.norm(f)
        z_cross = np.cross([0.0, 0.0, 1.0], [f[0], f[1], 0.0])
        np.testing.assert_allclose(e, z_cross / np.linalg.norm(z_cross), atol=ROT_TOL)
    R = att.R_enu_flu
    # a proper rotation, whose body z axis is the thrust direction f / |f|
    np.testing.assert_allclose(R @ R.T, np.eye(3), atol=ROT_TOL)
    assert np.linalg.det(R) == pytest.approx(1.0, abs=ROT_TOL)
    np.testing.assert_allclose(R[:, 2], f / np.linalg.norm(f), atol=ROT_TOL)
    # the heading rotates about body z only: R(h) = R(0) Rz(h)
    R0 = attitude_from_input(u, MASS, G, 0.0).R_enu_flu
    np.testing.assert_allclose(R0.T @ R, _rz(heading), atol=ROT_TOL)
    # zero heading is the principal rotation (phi, e) of (38)
    np.testing.assert_allclose(R0, axis_angle_dcm(e, att.tilt_rad), atol=ROT_TOL)
    # unit quaternion, w >= 0, the same rotation
    q = att.q_enu_flu
    assert np.linalg.norm(q) == pytest.approx(1.0, abs=ROT_TOL)
    assert q[0] >= 0.0
    np.testing.assert_allclose(quat_to_dcm(q), R, atol=ROT_TOL)


@settings(max_examples=300, deadline=None)
@given(tilt=_tilt, az=_az, mag=_mag, heading=_heading)
def test_round_trip_input_attitude_input(
    tilt: float, az: float, mag: float, heading: float
) -> None:
    """u -> (|f|, q_enu_flu) -> u, to 1e-9 m/s^2 (measured <= 2e-11 at tilts >= 1e-3 rad)."""
    u = _u_in_cone(tilt, az, mag)
    att = attitude_from_input(u, MASS, G, heading)
    back = input_from_attitude(att.thrust_n, att.q_enu_flu, MASS, G)
    np.testing.assert_allclose(back, u, rtol=0, atol=1e-9)


def test_round_trip_at_tiny_tilt() -> None:
    for tilt in (3e-8, 1e-8):
        u = _u_in_cone(tilt, 0.3, F_MAX)
        att = attitude_from_input(u, MASS, G)
        assert att.tilt_rad == pytest.approx(tilt, rel=1e-6)
        back = input_from_attitude(att.thrust_n, att.q_enu_flu, MASS, G)
        np.testing.assert_allclose(back, u, rtol=0, atol=1e-9)


def test_heading_zero_is_body_x_east() -> None:
    R = attitude_from_input(np.zeros(3), MASS, G, 0.0).R_enu_flu
    np.testing.assert_allclose(R @ [1.0, 0.0, 0.0], [1.0, 0.0, 0.0], atol=ROT_TOL)  # x -> East
    R = attitude_from_input(np.zeros(3), MASS, G, math.pi / 2).R_enu_flu
    np.testing.assert_allclose(R @ [1.0, 0.0, 0.0], [0.0, 1.0, 0.0], atol=ROT_TOL)  # x -> North


def test_acceleration_east_tilts_about_north() -> None:
    """u = [a, 0, 0]: f leans East; e = Z x East = North, a positive rotation about North."""
    att = attitude_from_input([1.0, 0.0, 0.0], MASS, G)
    np.testing.assert_allclose(att.axis_enu, [0.0, 1.0, 0.0], atol=ROT_TOL)
    assert att.tilt_rad == pytest.approx(math.atan2(1.0, G))
    assert att.R_enu_flu[0, 2] > 0.0  # body z has a positive East component


# ------------------------------------------------------------------------------ saturation


@settings(max_examples=300, deadline=None)
@given(ux=st.floats(-30.0, 30.0), uy=st.floats(-30.0, 30.0), uz=st.floats(-40.0, 40.0))
def test_saturate_input_keeps_the_true_limits(ux: float, uy: float, uz: float) -> None:
    u, changed = saturate_input([ux, uy, uz], MASS, G, PHI_MAX, F_MIN, F_MAX)
    f = thrust_vector_n(u, MASS, G)
    # 1e-12: round-off of the rescaling
    assert math.acos(min(1.0, f[2] / np.linalg.norm(f))) <= PHI_MAX + 1e-7  # acos near 0: 1e-7
    assert np.hypot(f[0], f[1]) <= f[2] * math.tan(PHI_MAX) + 1e-12
    assert f[2] >= F_MIN - 1e-12
    assert F_MIN - 1e-12 <= np.linalg.norm(f) <= F_MAX + 1e-12
    f_in = thrust_vector_n([ux, uy, uz], MASS, G)
    inside = F_MIN <= f_in[2] <= F_MAX * math.cos(PHI_MAX) and np.hypot(f_in[0], f_in[1]) <= f_in[
        2
    ] * math.tan(PHI_MAX)
    if inside:  # identity inside (up to the m (u + g) / m - g round trip)
        assert not changed
        np.testing.assert_allclose(u, [ux, uy, uz], rtol=0, atol=1e-12)
    else:
        assert changed


@settings(max_examples=100, deadline=None)
@given(tilt=_tilt, az=_az, fz=st.floats(F_MIN, F_MAX * math.cos(PHI_MAX)))
def test_saturate_input_is_identity_inside(tilt: float, az: float, fz: float) -> None:
    r = fz * math.tan(tilt)
    u = np.array([r * math.cos(az), r * math.sin(az), fz]) / MASS - np.array([0.0, 0.0, G])
    out, changed = saturate_input(u, MASS, G, PHI_MAX, F_MIN, F_MAX)
    np.testing.assert_allclose(out, u, rtol=0, atol=1e-12)
    assert not changed or tilt > PHI_MAX * (1 - 1e-12)  # only the boundary may round either way


def test_saturate_input_examples() -> None:
    # free fall request: fz clipped up to f_min, the vector kept vertical
    u, changed = saturate_input([0.0, 0.0, -G], MASS, G, PHI_MAX, F_MIN, F_MAX)
    assert changed
    np.testing.assert_allclose(thrust_vector_n(u, MASS, G), [0.0, 0.0, F_MIN], atol=1e-12)
    # hard sideways request: f_xy shortened to fz tan(phi_max), fz kept
    u, changed = saturate_input([5.0, 0.0, 0.0], MASS, G, PHI_MAX, F_MIN, F_MAX)
    assert changed
    np.testing.assert_allclose(
        thrust_vector_n(u, MASS, G), [G * math.tan(PHI_MAX), 0.0, G], atol=1e-12
    )


# ------------------------------------------------------------------------------ frames


def test_enu_ned_vectors() -> None:
    np.testing.assert_array_equal(enu_to_ned([1.0, 2.0, 3.0]), [2.0, 1.0, -3.0])
    np.testing.assert_array_equal(ned_to_enu([2.0, 1.0, -3.0]), [1.0, 2.0, 3.0])
    np.testing.assert_array_equal(enu_to_ned([1.0, 2.0, 3.0]), T_NED_ENU @ [1.0, 2.0, 3.0])


@settings(max_examples=100, deadline=None)
@given(v=st.tuples(*(st.floats(-1e6, 1e6),) * 3))
def test_enu_ned_round_trip(v: tuple[float, float, float]) -> None:
    np.testing.assert_array_equal(ned_to_enu(enu_to_ned(v)), v)  # a permutation and a sign: exact
    np.testing.assert_array_equal(enu_to_ned(ned_to_enu(v)), v)


@settings(max_examples=200, deadline=None)
@given(q=_quats())
def test_q_ned_frd_matches_the_matrix_form(q: np.ndarray) -> None:
    q_ned = q_ned_frd_from_q_enu_flu(q)
    np.testing.assert_allclose(
        quat_to_dcm(q_ned), T_NED_ENU @ quat_to_dcm(q) @ T_FLU_FRD, atol=ROT_TOL
    )
    assert np.linalg.norm(q_ned) == pytest.approx(1.0, abs=ROT_TOL) and q_ned[0] >= 0.0
    # round trip, up to the sign of q (both represent the same rotation)
    back = q_enu_flu_from_q_ned_frd(q_ned)
    q_canon = -q if q[0] < 0 else q
    if abs(q[0]) > 1e-9:  # away from w = 0, where the canonical sign is ambiguous
        np.testing.assert_allclose(back, q_canon, atol=ROT_TOL)
    np.testing.assert_allclose(quat_to_dcm(back), quat_to_dcm(q), atol=ROT_TOL)


def test_identity_enu_flu_is_yaw_plus_90_in_ned_frd() -> None:
    """Body x East, level: in NED/FRD that is yaw = +90 deg."""
    q = q_ned_frd_from_q_enu_flu([1.0, 0.0, 0.0, 0.0])
    R = quat_to_dcm(q)
    np.testing.assert_allclose(R @ [1.0, 0.0, 0.0], [0.0, 1.0, 0.0], atol=ROT_TOL)  # x -> East
    np.testing.assert_allclose(R @ [0.0, 0.0, 1.0], [0.0, 0.0, 1.0], atol=ROT_TOL)  # z -> Down
    assert math.degrees(math.atan2(R[1, 0], R[0, 0])) == pytest.approx(90.0, abs=1e-10)
    np.testing.assert_allclose(q, [math.sqrt(0.5), 0.0, 0.0, math.sqrt(0.5)], atol=ROT_TOL)


def test_hover_setpoint_in_ned_is_level_with_body_z_down() -> None:
    """The MPC's hover command, as MAVLink would carry it: body z (FRD) points Down."""
    att = attitude_from_input(np.zeros(3), MASS, G)
    R = quat_to_dcm(q_ned_frd_from_q_enu_flu(att.q_enu_flu))
    np.testing.assert_allclose(R[:, 2], [0.0, 0.0, 1.0], atol=ROT_TOL)


@settings(max_examples=200, deadline=None)
@given(q=_quats())
def test_dcm_quat_round_trip(q: np.ndarray) -> None:
    R = quat_to_dcm(q)
    np.testing.assert_allclose(R @ R.T, np.eye(3), atol=ROT_TOL)
    q2 = dcm_to_quat(R)
    assert np.linalg.norm(q2) == pytest.approx(1.0, abs=ROT_TOL) and q2[0] >= 0.0
    np.testing.assert_allclose(quat_to_dcm(q2), R, atol=ROT_TOL)
    # q and -q are the same rotation: compare up to sign
    assert min(np.linalg.norm(q2 - q), np.linalg.norm(q2 + q)) <= 1e-9


@pytest.mark.parametrize(
    "axis", [(1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0), (1.0, 1.0, 0.0), (1.0, -2.0, 3.0)]
)
@pytest.mark.parametrize("angle", [0.0, 0.5, math.pi / 2, math.pi - 1e-6, math.pi])
def test_dcm_to_quat_every_branch(axis: tuple[float, float, float], angle: float) -> None:
    """Near and at pi every branch of Shepperd's method is taken (trace <= 0)."""
    e = np.array(axis) / np.linalg.norm(axis)
    R = axis_angle_dcm(e, angle)
    q = dcm_to_quat(R)
    np.testing.assert_allclose(quat_to_dcm(q), R, atol=ROT_TOL)
    expected = np.concatenate([[math.cos(angle / 2)], math.sin(angle / 2) * e])
    assert min(np.linalg.norm(q - expected), np.linalg.norm(q + expected)) <= 1e-9


@settings(max_examples=100, deadline=None)
@given(p=_quats(), q=_quats())
def test_quat_mul_composes_rotations(p: np.ndarray, q: np.ndarray) -> None:
    np.testing.assert_allclose(
        quat_to_dcm(quat_mul(p, q)), quat_to_dcm(p) @ quat_to_dcm(q), atol=ROT_TOL
    )


def test_normalized_thrust_and_max_thrust_from_hover() -> None:
    assert normalized_thrust(5.0, 20.0) == 0.25
    assert normalized_thrust(25.0, 20.0) == 1.0  # clipped
    assert normalized_thrust(-1.0, 20.0) == 0.0
    with pytest.raises(ValueError, match="max_thrust_n"):
        normalized_thrust(1.0, 0.0)
    t_max = max_thrust_from_hover(1.0, G, 0.5)
    assert t_max == pytest.approx(2 * G)
    assert normalized_thrust(1.0 * G, t_max) == pytest.approx(0.5)  # hover maps back to 0.5
    for bad in (0.0, 1.0, -0.1, 1.5):
        with pytest.raises(ValueError, match="hover_thrust_norm"):
            max_thrust_from_hover(1.0, G, bad)
