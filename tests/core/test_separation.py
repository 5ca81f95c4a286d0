"""The rotation-invariant separation rule (core/separation.py, core/separation_qp.py)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from mavformation.core.mpc import FormationMpc
from mavformation.core.params import MpcConfig
from mavformation.core.separation import (
    SeparationPlanner,
    SeparationRows,
    ellipsoid_scale,
    halfspaces,
    rotate_z,
    step_indices,
)

finite = st.floats(-5.0, 5.0, allow_nan=False)


def test_step_indices_cover_the_horizon_evenly() -> None:
    assert step_indices(80, 20).tolist() == list(range(4, 81, 4))
    assert step_indices(10, 50).tolist() == list(range(1, 11))


def test_cylinder_normal_is_the_line_between_the_pair_and_delta_is_d() -> None:
    rel = np.array([[[3.0, 4.0, 7.0]]])  # z is not a rule axis for D = [1, 1, 0]
    nu, delta = halfspaces(rel, rel[:, 0], ellipsoid_scale(np.array([[1.0, 1.0, 0.0]])))
    assert nu[0, 0] == pytest.approx([0.6, 0.8, 0.0])
    assert delta[0, 0] == pytest.approx(1.0)


def test_slab_is_the_papers_axis_rule() -> None:
    rel = np.array([[[5.0, -0.3, 1.0]]])
    nu, delta = halfspaces(rel, rel[:, 0], ellipsoid_scale(np.array([[0.0, 1.45, 0.0]])))
    assert nu[0, 0] == pytest.approx([0.0, -1.0, 0.0])
    assert delta[0, 0] == pytest.approx(1.45)


@settings(max_examples=200, deadline=None)
@given(
    st.tuples(finite, finite, finite),
    st.tuples(finite, finite, finite),
    st.tuples(st.floats(0.6, 2.0), st.floats(0.6, 2.0), st.sampled_from([0.0, 0.8])),
)
def test_the_halfspace_lies_outside_the_ellipsoid(
    rel: tuple[float, float, float], x: tuple[float, float, float], d: tuple[float, float, float]
) -> None:
    """LSC's argument: |E x| >= m^T E x, so any x in the half-space keeps |E x| >= 1."""
    d_m = np.array([d])
    e = ellipsoid_scale(d_m)[0]
    r = np.array(rel)
    if np.linalg.norm(r * e) < 1e-6:
        return
    nu, delta = halfspaces(r[None, None, :], r[None, :], ellipsoid_scale(d_m))
    xv = np.array(x)
    if float(nu[0, 0] @ xv) >= float(delta[0, 0]):
        assert np.linalg.norm(xv * e) >= 1.0 - 1e-9
    # and the linearisation point itself, scaled onto the ellipsoid, is on the plane (tangent)
    on = r / np.linalg.norm(r * e)
    assert float(nu[0, 0] @ on) == pytest.approx(float(delta[0, 0]))


@settings(max_examples=50, deadline=None)
@given(st.floats(-math.pi, math.pi), st.tuples(finite, finite, finite))
def test_cylinder_rows_turn_with_the_pair(angle: float, rel: tuple[float, float, float]) -> None:
    """Rotation invariance: rotating the pair about z rotates the normals, keeps delta."""
    r = np.array(rel)
    if math.hypot(r[0], r[1]) < 1e-6:
        return
    scale = ellipsoid_scale(np.array([[1.0, 1.0, 0.0]]))
    nu, delta = halfspaces(r[None, None, :], r[None, :], scale)
    rr = rotate_z(r, np.asarray(angle))
    nu_r, delta_r = halfspaces(rr[None, None, :], rr[None, :], scale)
    assert nu_r[0, 0] == pytest.approx(rotate_z(nu[0, 0], np.asarray(angle)), abs=1e-9)
    assert delta_r[0, 0] == pytest.approx(delta[0, 0])


def _cfg(**kw: object) -> MpcConfig:
    return MpcConfig(separation_rule="halfspace", separation_rows_per_neighbour=10, **kw)  # type: ignore[arg-type]


def test_the_block_writes_its_coefficients_into_both_copies_of_a() -> None:
    mpc = FormationMpc(_cfg(solver="daqp"), separation_neighbours=2)
    sep = mpc._sep  # noqa: SLF001 (white-box check of the block's index map)
    assert sep is not None
    rng = np.random.default_rng(1)
    nrm = rng.normal(size=(2, 10, 3))
    nrm /= np.linalg.norm(nrm, axis=2, keepdims=True)
    rows = SeparationRows(nrm, rng.normal(size=(2, 10)), np.array([True, False]))
    l = np.zeros(mpc.n_rows)
    q = np.zeros(mpc.n_variables)
    sep.write(rows, np.zeros(240), l, q, 1e3)
    c = sep.coefficients(rows)
    block = sep.A_csc.toarray()[sep.row0 : sep.row0 + sep.n_rows]
    assert np.array_equal(block[:, : c.shape[1]], c)
    assert np.array_equal(sep.A_csc.toarray(), sep.A_dense)
    assert q[sep.slack0 : sep.slack0 + 2].tolist() == [1e3, 0.0]


@pytest.mark.parametrize("solver", ["daqp", "osqp"])
def test_a_vehicle_does_not_fly_into_a_neighbour_in_its_path(solver: str) -> None:
    """Hovering at the origin with its reference 3 m east, behind a neighbour held at 1.5 m
    east: every predicted position stays outside the 1 m cylinder around the neighbour, while
    the rows-off problem flies straight through it."""
    cfg = _cfg(solver=solver)
    n = cfg.horizon_n
    ref = np.tile([3.0, 0.05, 2.0], (n, 1))
    nb = np.array([[1.5, 0.0, 2.0]])
    xi = np.concatenate([np.zeros(6), [0.0, 0.0, 2.0]])
    lo, hi = np.full(3, -np.inf), np.full(3, np.inf)
    free = FormationMpc(MpcConfig(solver=solver)).solve(xi, np.zeros(3), ref, lo, hi)
    dist_free = np.linalg.norm(free.predicted_y_enu_m[:, :2] - nb[0, :2], axis=1).min()
    planner = SeparationPlanner((7,), n, cfg.ts_s, 10, 2.0, 1.0, 0.05, 0.1)
    mpc = FormationMpc(cfg, separation_neighbours=1)
    own = np.array([0.0, 0.0, 2.0])
    for _ in range(3):  # the normals follow the previous plan
        rows = planner.rows(
            0.0, own, ref[0], (7,), nb, np.zeros((1, 3)), np.zeros(1), np.array([[1.0, 1.0, 0.0]]),
            1.0,
        )  # fmt: skip
        step = mpc.solve(xi, np.zeros(3), ref, lo, hi, rows)
        planner.remember_plan(step.predicted_y_enu_m)
    y = step.predicted_y_enu_m[planner.steps - 1]
    dist = np.linalg.norm(y[:, :2] - nb[0, :2], axis=1).min()
    assert dist_free < 0.5
    assert dist >= 1.0 - 2e-3, dist
    assert step.max_violation_m <= 2e-3


def test_paper_rule_qp_is_unchanged() -> None:
    """With the paper's rule no block is added, whatever the budget asked."""
    a = FormationMpc(MpcConfig())
    b = FormationMpc(MpcConfig(), separation_neighbours=3)
    assert (a.n_rows, a.n_variables) == (b.n_rows, b.n_variables)


def test_deadlock_rule_turns_the_goal_right_after_no_progress() -> None:
    """Blocked (the rows bind, the slot is beyond them) without progress for 2 s: the
    reference horizon turns 60 deg clockwise about where the vehicle got stuck; released once
    the vehicle is closer to its slot than when it was stuck."""
    planner = SeparationPlanner((2,), 80, 0.02, 10, 2.0, math.radians(60), 0.05, 0.1)
    own = np.array([0.0, 0.0, 2.0])
    slot = np.array([3.0, 0.0, 2.0])  # beyond the neighbour
    nb = np.array([[1.0, 0.0, 2.0]])  # touching the 1 m cylinder: the rows bind
    args = (np.zeros((1, 3)), np.zeros(1), np.array([[1.0, 1.0, 0.0]]), 1.0)
    ref = np.tile(slot, (80, 1))
    for k in range(0, 100):  # just under 2 s at 50 Hz, no progress
        planner.rows(0.02 * k, own, slot, (2,), nb, *args)
        assert planner.rotated() == ()
        assert planner.steer(ref) is ref
    planner.rows(2.0, own, slot, (2,), nb, *args)
    assert planner.rotated() == (2,)
    turned = planner.steer(ref)[0]
    assert turned == pytest.approx([3.0 * 0.5, -3.0 * math.sqrt(3) / 2, 2.0])  # to the right
    planner.rows(2.04, np.array([1.0, -1.5, 2.0]), slot, (2,), nb, *args)  # past: released
    assert planner.rotated() == ()


def test_a_pushed_vehicle_is_not_in_deadlock() -> None:
    """The rows bind but the slot is on the vehicle's own side of them (a push, not a block),
    or the rule is a slab (no way round): the deadlock clock never runs."""
    for d, slot in (([1.0, 1.0, 0.0], [-0.5, 0.0, 2.0]), ([0.0, 1.0, 0.0], [0.0, 3.0, 2.0])):
        planner = SeparationPlanner((2,), 80, 0.02, 10, 2.0, math.radians(60), 0.05, 0.1)
        own = np.array([0.0, 0.0, 2.0])
        nb = np.array([[1.0, 1.0, 2.0]]) if d[0] == 0.0 else np.array([[1.0, 0.0, 2.0]])
        args = (np.zeros((1, 3)), np.zeros(1), np.array([d]), 1.0)
        for k in range(0, 200):
            planner.rows(0.02 * k, own, np.array(slot), (2,), nb, *args)
        assert planner.rotated() == ()
