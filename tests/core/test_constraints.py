"""Constraints of Problems 1 and 2: thrust pyramid (2), thrust rows, collision bounds (4)-(12)."""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from mavformation.core.constraints import (
    ActiveCollision,
    collision_bounds,
    cumulative_input_matrix,
    per_neighbour_rows,
    pyramid_faces,
    thrust_rows,
)

G = 9.81
PHI_MAX = math.radians(10.0)  # Source: paper Sec IV, phi_max = 10 deg


def _tilt(f: np.ndarray) -> float:
    return math.acos(f[2] / np.linalg.norm(f))  # (2)


# ---------------------------------------------------------------- pyramid inscribed in the cone


@settings(max_examples=300, deadline=None)
@given(
    n=st.integers(3, 16),
    phi_deg=st.floats(1.0, 60.0),
    tilt_frac=st.floats(0.0, 1.5),
    az=st.floats(-math.pi, math.pi),
    fz=st.floats(0.1, 50.0),
)
def test_every_f_inside_the_pyramid_is_inside_the_cone(
    n: int, phi_deg: float, tilt_frac: float, az: float, fz: float
) -> None:
    phi = math.radians(phi_deg)
    faces = pyramid_faces(n, phi)
    # Samples concentrate around the cone (tilt up to 1.5 phi), where the implication can fail.
    r = fz * math.tan(min(tilt_frac * phi, math.radians(89.0)))
    f = np.array([r * math.cos(az), r * math.sin(az), fz])
    if np.all(faces @ f <= 0.0):
        # 1e-12 rad: acos round-off near the boundary (the vertices lie exactly on the cone)
        assert _tilt(f) <= phi + 1e-12
    # Conversely the cone inscribed in the pyramid (half-angle atan(tan phi cos(pi/n))) is inside.
    if math.atan(r / fz) < math.atan(math.tan(phi) * math.cos(math.pi / n)) - 1e-9:
        assert np.all(faces @ f <= 0.0)


@pytest.mark.parametrize("n", [3, 4, 8, 12])
@pytest.mark.parametrize("phi_deg", [5.0, 10.0, 30.0])
def test_pyramid_is_inscribed_vertices_on_the_cone(n: int, phi_deg: float) -> None:
    phi = math.radians(phi_deg)
    faces = pyramid_faces(n, phi)
    assert faces.shape == (n, 3)
    radius = math.tan(phi)  # cone radius at fz = 1
    for i in range(n):
        j = (i + 1) % n
        # Vertex: faces i and j both tight at fz = 1
        M = faces[[i, j], :2]
        rhs = -faces[[i, j], 2]
        v = np.linalg.solve(M, rhs)
        # On the cone (1e-12: one 2x2 solve of O(1) numbers)
        assert np.hypot(*v) == pytest.approx(radius, rel=1e-12)
        # Half-way between the face normals, and inside (tight or satisfied) every other face
        th_mid = 2 * math.pi * (i + 0.5) / n
        np.testing.assert_allclose(
            v, radius * np.array([math.cos(th_mid), math.sin(th_mid)]), rtol=0, atol=1e-12
        )
        assert np.all(faces @ np.array([v[0], v[1], 1.0]) <= 1e-12)
        # Face midpoint: along face i's normal, at cos(pi/n) of the cone radius, tight on face i
        mid = radius * math.cos(math.pi / n) * faces[i, :2]
        f_mid = np.array([mid[0], mid[1], 1.0])
        assert faces[i] @ f_mid == pytest.approx(0.0, abs=1e-12)
        others = np.delete(faces, i, axis=0) @ f_mid
        assert np.all(others < 0.0)
    # Face normals are unit in the (fx, fy) plane, evenly spaced from 0
    np.testing.assert_allclose(np.hypot(faces[:, 0], faces[:, 1]), 1.0, rtol=1e-15)
    np.testing.assert_allclose(faces[0, :2], [1.0, 0.0], atol=1e-15)


@settings(max_examples=200, deadline=None)
@given(
    fz=st.floats(2.0, 20.0 * math.cos(PHI_MAX)),
    tilt_frac=st.floats(0.0, 1.0),
    az=st.floats(-math.pi, math.pi),
)
def test_fz_limits_imply_magnitude_limits_inside_the_cone(
    fz: float, tilt_frac: float, az: float
) -> None:
    """f_min <= fz <= f_max cos(phi_max) inside the cone implies f_min <= |f| <= f_max."""
    r = fz * math.tan(tilt_frac * PHI_MAX)
    f = np.array([r * math.cos(az), r * math.sin(az), fz])
    # 1e-12 N: round-off of tan/cos products
    assert 2.0 - 1e-12 <= np.linalg.norm(f) <= 20.0 + 1e-12


# ---------------------------------------------------------------- thrust rows in Delta U


def test_cumulative_input_matrix() -> None:
    S = cumulative_input_matrix(4)
    dU = np.arange(12, dtype=float)
    for t in range(4):
        np.testing.assert_array_equal(
            S[3 * t : 3 * t + 3] @ dU, dU.reshape(4, 3)[: t + 1].sum(axis=0)
        )


@settings(max_examples=100, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), n_faces=st.integers(3, 12), m=st.integers(1, 6))
def test_thrust_rows_are_the_constraints_on_the_future_thrust(
    seed: int, n_faces: int, m: int
) -> None:
    """Row block t of A dU vs its bounds is exactly the pyramid and fz test of
    f(k+t) = m (u_prev + S_t dU + g e3)."""
    rng = np.random.default_rng(seed)
    mass = float(rng.uniform(0.5, 2.0))
    rows = thrust_rows(m, n_faces, PHI_MAX, 2.0, 40.0, mass, G)
    S = cumulative_input_matrix(m)
    assert rows.A.shape == (m * (n_faces + 1), 3 * m)
    assert rows.fz_min_n == 2.0
    assert rows.fz_max_n == pytest.approx(40.0 * math.cos(PHI_MAX), rel=1e-15)
    u_prev = rng.normal(scale=[0.8, 0.8, 2.0])
    dU = rng.normal(scale=0.6, size=3 * m)
    lo, hi = rows.bounds(u_prev)
    v = rows.A @ dU
    k = n_faces + 1
    for t in range(m):
        f = mass * (u_prev + S[3 * t : 3 * t + 3] @ dU + np.array([0.0, 0.0, G]))
        blk = slice(k * t, k * (t + 1))
        # The margins are the same numbers computed two ways: 1e-12 N is round-off.
        np.testing.assert_allclose(v[blk][:n_faces] - hi[blk][:n_faces], rows.faces @ f, atol=1e-12)
        assert np.all(np.isneginf(lo[blk][:n_faces]))
        assert v[blk][-1] - lo[blk][-1] == pytest.approx(f[2] - 2.0, abs=1e-12)
        assert hi[blk][-1] - v[blk][-1] == pytest.approx(rows.fz_max_n - f[2], abs=1e-12)
        direct = bool(np.all(rows.faces @ f <= 0.0) and 2.0 <= f[2] <= rows.fz_max_n)
        margin = min(
            float(np.min(np.abs(rows.faces @ f))),
            abs(f[2] - 2.0),
            abs(f[2] - rows.fz_max_n),
        )
        if margin > 1e-9:  # away from a boundary the "iff" is exact
            assert direct == bool(np.all(lo[blk] <= v[blk]) and np.all(v[blk] <= hi[blk]))


def test_thrust_rows_dU_zero_is_feasible_at_hover() -> None:
    rows = thrust_rows(5, 8, PHI_MAX, 2.0, 20.0, 1.0, G)
    lo, hi = rows.bounds(np.zeros(3))
    v = rows.A @ np.zeros(15)
    assert np.all(lo <= v) and np.all(v <= hi)


# ---------------------------------------------------------------- collision bounds (4)-(12)


def _nb(i: int, pos: tuple[float, float, float], d: tuple[float, float, float]) -> ActiveCollision:
    return ActiveCollision(i, np.array(pos, dtype=float), np.array(d, dtype=float))


def test_sign_rule_ahead_and_behind() -> None:
    own = np.array([0.0, 3.0, 2.0])
    # Source: paper eqs (4)-(12): r_i,a - r_j,a > 0  ->  y_i,a >= r_j,a + d_a
    lo, hi = collision_bounds(own, [_nb(1, (5.0, 2.0, 2.5), (0.5, 1.0, 0.3))])
    # x: own 0 < 5 -> otherwise branch: y_x <= 5 - 0.5; y: own 3 > 2 -> y_y >= 2 + 1;
    # z: own 2 < 2.5 -> y_z <= 2.5 - 0.3
    np.testing.assert_array_equal(lo, [-np.inf, 3.0, -np.inf])
    np.testing.assert_array_equal(hi, [4.5, np.inf, 2.2])


@pytest.mark.parametrize("rule", ["ignore", "order"])
def test_sign_rule_tie_goes_to_the_otherwise_branch(rule: str) -> None:
    """r_i,a == r_j,a is not > 0: the "otherwise" branch, r_j,a - y_i,a >= d_a."""
    own = np.array([1.0, 2.0, 2.0])
    lo, hi = collision_bounds(own, [_nb(1, (1.0, 2.0, 2.0), (0.5, 1.0, 0.0))], rule)
    np.testing.assert_array_equal(lo, [-np.inf, -np.inf, -np.inf])
    z_hi = 2.0 if rule == "order" else np.inf  # d_z = 0: a row only under "order"
    np.testing.assert_array_equal(hi, [0.5, 1.0, z_hi])
    assert per_neighbour_rows(own, _nb(1, (1.0, 2.0, 2.0), (0.5, 1.0, 0.0)), rule)[:2] == [
        (0, -math.inf, 0.5),
        (1, -math.inf, 1.0),
    ]


def test_zero_axis_rule() -> None:
    own = np.array([0.0, 3.0, 2.0])
    nb = _nb(1, (5.0, 2.0, 2.0), (0.0, 1.0, 0.0))  # the paper's D = [0 1 0] of Fig 10
    lo, hi = collision_bounds(own, [nb], "ignore")
    np.testing.assert_array_equal(lo, [-np.inf, 3.0, -np.inf])
    np.testing.assert_array_equal(hi, [np.inf, np.inf, np.inf])
    lo, hi = collision_bounds(own, [nb], "order")  # no overtaking along x, no crossing in z
    np.testing.assert_array_equal(lo, [-np.inf, 3.0, -np.inf])
    np.testing.assert_array_equal(hi, [5.0, np.inf, 2.0])


def test_no_neighbours_is_unconstrained() -> None:
    lo, hi = collision_bounds(np.zeros(3), [])
    assert np.all(np.isneginf(lo)) and np.all(np.isposinf(hi))


_coord = st.one_of(st.integers(-3, 3).map(float), st.floats(-5.0, 5.0))  # integers give ties
_dist = st.one_of(st.sampled_from([0.0, 0.5, 1.0]), st.floats(0.0, 3.0))


@settings(max_examples=300, deadline=None)
@given(
    own=st.tuples(_coord, _coord, _coord),
    nbs=st.lists(
        st.tuples(st.tuples(_coord, _coord, _coord), st.tuples(_dist, _dist, _dist)), max_size=6
    ),
    rule=st.sampled_from(["ignore", "order"]),
)
def test_merged_bounds_equal_the_per_neighbour_rows(
    own: tuple[float, float, float],
    nbs: list[tuple[tuple[float, float, float], tuple[float, float, float]]],
    rule: str,
) -> None:
    own_a = np.array(own)
    active = [_nb(i + 1, p, d) for i, (p, d) in enumerate(nbs)]
    lo, hi = collision_bounds(own_a, active, rule)
    exp_lo, exp_hi = [-math.inf] * 3, [math.inf] * 3
    n_rows = 0
    for nb in active:
        rows = per_neighbour_rows(own_a, nb, rule)
        n_rows += len(rows)
        for a, r_lo, r_hi in rows:
            # each row is one-sided and follows the sign rule (4)-(12)
            d = float(nb.d_m[a])
            if own_a[a] - nb.pos_enu_m[a] > 0.0:
                assert (r_lo, r_hi) == (nb.pos_enu_m[a] + d, math.inf)
            else:
                assert (r_lo, r_hi) == (-math.inf, nb.pos_enu_m[a] - d)
            exp_lo[a] = max(exp_lo[a], r_lo)
            exp_hi[a] = min(exp_hi[a], r_hi)
        # d_a = 0 axes: skipped under "ignore", kept under "order"
        n_zero = int(np.sum(nb.d_m == 0.0))
        assert len(rows) == (3 - n_zero if rule == "ignore" else 3)
    np.testing.assert_array_equal(lo, exp_lo)
    np.testing.assert_array_equal(hi, exp_hi)


# ---------------------------------------------------------------- moving neighbours (extension)


def _moving_neighbours(max_size: int) -> st.SearchStrategy[list[Any]]:
    """(position, D, velocity, age) of up to max_size neighbours."""
    return st.lists(
        st.tuples(
            st.tuples(_coord, _coord, _coord),
            st.tuples(_dist, _dist, _dist),
            st.tuples(*(st.floats(-3.0, 3.0),) * 3),
            st.floats(0.0, 2.0),
        ),
        max_size=max_size,
    )


@settings(max_examples=100, deadline=None)
@given(
    own=st.tuples(_coord, _coord, _coord),
    nbs=_moving_neighbours(4),
    rule=st.sampled_from(["ignore", "order"]),
    max_extrap=st.floats(0.0, 2.0),
)
def test_neighbour_motion_bounds_extrapolate_the_held_bounds(
    own: tuple[float, float, float],
    nbs: list[Any],
    rule: str,
    max_extrap: float,
) -> None:
    """The constant-velocity extension: at zero velocity every row is the paper's held bound;
    otherwise row s holds the neighbour at r_j + v_j clip(age + s Ts, 0, max_extrapolation)."""
    from mavformation.core import constraints

    motion = constraints.neighbour_motion_bounds
    own_a = np.array(own)
    horizon = 0.02 * np.arange(1, 81)
    moving = [
        ActiveCollision(i + 1, np.array(p), np.array(d), np.array(v), age)
        for i, (p, d, v, age) in enumerate(nbs)
    ]
    held = [ActiveCollision(a.neighbour_id, a.pos_enu_m, a.d_m, np.zeros(3)) for a in moving]
    lo, hi = motion(own_a, held, horizon, max_extrap, rule)
    lo3, hi3 = collision_bounds(own_a, held, rule)
    assert lo.shape == hi.shape == (80, 3)
    np.testing.assert_array_equal(lo, np.broadcast_to(lo3, (80, 3)))
    np.testing.assert_array_equal(hi, np.broadcast_to(hi3, (80, 3)))
    lo, hi = motion(own_a, moving, horizon, max_extrap, rule)
    for s in (0, 40, 79):
        shifted = [
            ActiveCollision(
                a.neighbour_id,
                a.pos_enu_m + a.vel_enu_m_s * min(max(a.age_s + horizon[s], 0.0), max_extrap),
                a.d_m,
            )
            for a in moving
        ]
        # the side is still chosen from the measured positions: compare axis by axis where the
        # shifted neighbour is on the same side as the measured one
        ref_lo, ref_hi = collision_bounds(own_a, shifted, rule)
        same_side = all(
            (own_a[a] - m.pos_enu_m[a] > 0.0) == (own_a[a] - sh.pos_enu_m[a] > 0.0)
            for m, sh in zip(moving, shifted, strict=True)
            for a in range(3)
        )
        if same_side:
            # 1e-12 m: r + v t computed in two orders
            np.testing.assert_allclose(lo[s], ref_lo, rtol=0, atol=1e-12)
            np.testing.assert_allclose(hi[s], ref_hi, rtol=0, atol=1e-12)


# ---------------------------------------------------------------- batched forms (the agent's path)


@settings(max_examples=200, deadline=None)
@given(
    own=st.tuples(_coord, _coord, _coord),
    nbs=_moving_neighbours(6),
    rule=st.sampled_from(["ignore", "order"]),
    max_extrap=st.floats(0.0, 2.0),
)
def test_batched_bounds_equal_the_loops(
    own: tuple[float, float, float], nbs: list[Any], rule: str, max_extrap: float
) -> None:
    """merged_bounds / merged_motion_bounds / dominant_axes equal the per-neighbour loops
    (collision_bounds, neighbour_motion_bounds, agent.dominant_axis) exactly."""
    from mavformation.agent.control import dominant_axis
    from mavformation.core.constraints import (
        dominant_axes,
        merged_bounds,
        merged_motion_bounds,
        neighbour_motion_bounds,
    )

    own_a = np.array(own)
    k = len(nbs)
    pos = np.array([p for p, _, _, _ in nbs], dtype=float).reshape(k, 3)
    d = np.array([d for _, d, _, _ in nbs], dtype=float).reshape(k, 3)
    vel = np.array([v for _, _, v, _ in nbs], dtype=float).reshape(k, 3)
    age = np.array([a for _, _, _, a in nbs], dtype=float)
    active = [ActiveCollision(i, pos[i], d[i], vel[i], age[i]) for i in range(k)]
    exp_h = collision_bounds(own_a, active, rule)
    for got, exp in zip(merged_bounds(own_a, pos, d, rule), exp_h, strict=True):
        np.testing.assert_array_equal(got, exp)
    horizon = 0.02 * np.arange(1, 81)
    got_m = merged_motion_bounds(own_a, pos, d, vel, age, horizon, max_extrap, rule)
    exp_m = neighbour_motion_bounds(own_a, active, horizon, max_extrap, rule)
    for got, exp in zip(got_m, exp_m, strict=True):
        assert got.shape == (80, 3)
        np.testing.assert_array_equal(got, exp)
    rel = own_a - pos
    exp_d = np.array([dominant_axis(rel[i], d[i]) for i in range(k)]).reshape(k, 3)
    np.testing.assert_array_equal(dominant_axes(rel, d), exp_d)


@settings(max_examples=100, deadline=None)
@given(u=st.tuples(*(st.floats(-5.0, 5.0),) * 3))
def test_thrust_bounds_into_equals_bounds(u: tuple[float, float, float]) -> None:
    rows = thrust_rows(5, 8, PHI_MAX, 1.0, 20.0, 1.2, G)
    lo, hi = np.empty((5, 9)), np.empty((5, 9))
    rows.bounds_into(np.array(u), lo, hi)
    exp_lo, exp_hi = rows.bounds(np.array(u))
    np.testing.assert_array_equal(lo.ravel(), exp_lo)
    np.testing.assert_array_equal(hi.ravel(), exp_hi)
