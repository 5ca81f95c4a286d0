"""Virtual structure (39)-(42) and its turning generalisation."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from mavformation.core.formation import VirtualStructure
from mavformation.core.params import Formation, FormationSlot, StructureTrajectory

LAMBDA, H, R_Y1 = 0.5, 2.0, 2.0  # Source: paper Sec IV, lambda = 0.5 m/s, h = 2 m; r_y1 (Fig 8)
ETA_F, TAU = 2.6, 1.5  # Source: paper Fig 8
# Source: paper eqs (40)-(42); rho3 is the mirror of rho2 (the paper prints rho2 twice)
RHO = {1: (0.0, 0.0, 0.0), 2: (-ETA_F, TAU, 0.0), 3: (-ETA_F, -TAU, 0.0)}


def _structure(traj: StructureTrajectory) -> VirtualStructure:
    return VirtualStructure(Formation(traj, tuple(FormationSlot(i, rho) for i, rho in RHO.items())))


def test_straight_line_is_eqs_39_to_42_exactly() -> None:
    vs = _structure(StructureTrajectory(origin_enu_m=(0.0, R_Y1, H), speed_m_s=LAMBDA))
    assert vs.vehicle_ids == (1, 2, 3)
    t = np.linspace(0.0, 60.0, 3001)
    for i, rho in RHO.items():
        ref = vs.reference_enu_m(i, t)
        # Source: paper eq (39): r_d(t) = [lambda t, r_y1, h]; (40)-(42): + rho_d^(i).
        # Exact: with heading 0 every rotation term is a product with 1.0 or 0.0.
        expected = np.column_stack(
            [LAMBDA * t + rho[0], np.full_like(t, R_Y1 + rho[1]), np.full_like(t, H + rho[2])]
        )
        np.testing.assert_array_equal(ref, expected)
    pos, psi = vs.pose(t)
    np.testing.assert_array_equal(
        pos, np.column_stack([LAMBDA * t, np.full_like(t, R_Y1), np.full_like(t, H)])
    )
    np.testing.assert_array_equal(psi, np.zeros_like(t))


def test_scalar_time_gives_one_row() -> None:
    vs = _structure(StructureTrajectory(origin_enu_m=(0.0, R_Y1, H), speed_m_s=LAMBDA))
    np.testing.assert_array_equal(vs.reference_enu_m(2, 4.0), [[2.0 - ETA_F, R_Y1 + TAU, H]])


@settings(max_examples=50, deadline=None)
@given(
    yaw_rate=st.floats(-0.5, 0.5).filter(lambda w: abs(w) > 1e-3),
    heading0=st.floats(-math.pi, math.pi),
    speed=st.floats(0.1, 3.0),
)
def test_turning_structure_keeps_its_shape_and_speed(
    yaw_rate: float, heading0: float, speed: float
) -> None:
    traj = StructureTrajectory(
        origin_enu_m=(1.0, 2.0, 3.0),
        speed_m_s=speed,
        heading0_enu_rad=heading0,
        yaw_rate_rad_s=yaw_rate,
    )
    vs = _structure(traj)
    t = np.linspace(0.0, 40.0, 4001)
    refs = {i: vs.reference_enu_m(i, t) for i in RHO}
    # rigid: the distances between the vehicles' references are those of the offsets, at all t.
    # Round-off of sin/cos of O(20 rad) angles scaled by O(10 m): 1e-9 m.
    for i, j in itertools.combinations(RHO, 2):
        d = np.linalg.norm(refs[i] - refs[j], axis=1)
        np.testing.assert_allclose(d, np.linalg.norm(np.subtract(RHO[i], RHO[j])), atol=1e-9)
    # the structure starts at the origin with heading0 and turns at yaw_rate
    pos, psi = vs.pose(t)
    np.testing.assert_allclose(pos[0], traj.origin_enu_m, atol=1e-12)
    np.testing.assert_allclose(psi, heading0 + yaw_rate * t, atol=1e-12)
    # speed lambda along [cos psi, sin psi]: on a circle the central difference at dt = 0.01 s is
    # tangent, of length speed sinc(yaw_rate dt): relative error (yaw_rate dt)^2 / 6 <= 4.2e-6
    dt = t[1] - t[0]
    vel = (pos[2:] - pos[:-2]) / (2 * dt)
    np.testing.assert_allclose(np.linalg.norm(vel, axis=1), speed, rtol=1e-5)
    heading = np.column_stack([np.cos(psi[1:-1]), np.sin(psi[1:-1]), np.zeros(t.size - 2)])
    np.testing.assert_allclose(vel, speed * heading, atol=speed * 5e-6)
    # vehicle 1 sits at the structure's origin (rho1 = 0)
    np.testing.assert_allclose(refs[1], pos, atol=1e-12)
    # the offsets are in the structure's frame: rho2 stays behind-left of the direction of travel
    rel = refs[2] - pos
    along = rel[:, 0] * np.cos(psi) + rel[:, 1] * np.sin(psi)
    left = -rel[:, 0] * np.sin(psi) + rel[:, 1] * np.cos(psi)
    np.testing.assert_allclose(along, -ETA_F, atol=1e-9)
    np.testing.assert_allclose(left, TAU, atol=1e-9)


def test_turn_closes_a_circle() -> None:
    w = 2 * math.pi / 20.0  # one full turn in 20 s
    vs = _structure(
        StructureTrajectory(origin_enu_m=(0.0, 0.0, 2.0), speed_m_s=1.0, yaw_rate_rad_s=w)
    )
    pos, _ = vs.pose(np.array([0.0, 10.0, 20.0]))
    radius = 1.0 / w
    np.testing.assert_allclose(pos[0], [0.0, 0.0, 2.0], atol=1e-12)
    np.testing.assert_allclose(pos[1], [0.0, 2 * radius, 2.0], atol=1e-12)  # half turn: left
    np.testing.assert_allclose(pos[2], [0.0, 0.0, 2.0], atol=1e-12)


def test_climb_rate() -> None:
    vs = _structure(
        StructureTrajectory(origin_enu_m=(0.0, 0.0, 2.0), speed_m_s=0.0, climb_rate_m_s=0.5)
    )
    np.testing.assert_allclose(vs.reference_enu_m(1, np.array([4.0]))[0], [0.0, 0.0, 4.0])


def test_unknown_vehicle() -> None:
    vs = _structure(StructureTrajectory())
    with pytest.raises(KeyError):
        vs.reference_enu_m(9, np.array([0.0]))


def test_straight_leg_then_turn_is_continuous_and_keeps_speed() -> None:
    traj = StructureTrajectory(
        origin_enu_m=(0.0, 0.0, 2.0), speed_m_s=1.0, yaw_rate_rad_s=0.2, turn_start_s=5.0
    )
    vs = _structure(traj)
    t = np.linspace(0.0, 15.0, 15001)
    pos, psi = vs.pose(t)
    # straight along +x until 5 s, exactly
    before = t <= 5.0
    np.testing.assert_allclose(pos[before, 0], t[before], atol=1e-12)
    np.testing.assert_allclose(pos[before, 1], 0.0, atol=1e-12)
    np.testing.assert_allclose(psi[before], 0.0, atol=0.0)
    # speed lambda everywhere (finite differences), heading rate 0.2 after the turn starts
    v = np.linalg.norm(np.diff(pos[:, :2], axis=0), axis=1) / np.diff(t)
    np.testing.assert_allclose(v, 1.0, rtol=1e-6)
    np.testing.assert_allclose(psi[-1], 0.2 * 10.0, atol=1e-12)


@settings(max_examples=50, deadline=None)
@given(
    heading0=st.floats(-math.pi, math.pi),
    yaw_rate=st.sampled_from([0.0, 0.1, -0.3]),
    climb=st.floats(-1.0, 1.0),
    t0=st.floats(0.0, 12.0),
)
def test_straight_leg_shortcut_equals_the_general_formula(
    heading0: float, yaw_rate: float, climb: float, t0: float
) -> None:
    """reference_enu_m's straight-leg path (every t before the turn) equals pose() + R_z rho."""
    traj = StructureTrajectory(
        origin_enu_m=(1.0, -2.0, 3.0), speed_m_s=0.7, heading0_enu_rad=heading0,
        yaw_rate_rad_s=yaw_rate, turn_start_s=8.0, climb_rate_m_s=climb,
    )  # fmt: skip
    vs = _structure(traj)
    t = t0 + 0.02 * np.arange(81)
    pos, psi = vs.pose(t)
    for i, (r0, r1, r2) in RHO.items():
        c, s = np.cos(psi), np.sin(psi)
        exp = pos + np.column_stack([c * r0 - s * r1, s * r0 + c * r1, np.full(t.size, r2)])
        np.testing.assert_allclose(vs.reference_enu_m(i, t), exp, rtol=0.0, atol=1e-12)
