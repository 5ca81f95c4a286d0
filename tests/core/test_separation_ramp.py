"""The reaction ramp while the half-space rows bind (``separation_delta_u_max_m_s2``) and the
prediction that does not count on a neighbour's retreat (``separation_approach_only``);
docs/mpc.md, "Reaction ramp while the rule binds", "Counting on a neighbour's retreat"."""

from __future__ import annotations

import math

import numpy as np

from mavformation.core.mpc import FormationMpc
from mavformation.core.params import MpcConfig
from mavformation.core.separation import SeparationPlanner

D = np.array([[1.0, 1.0, 0.0]])


def _planner() -> SeparationPlanner:
    return SeparationPlanner((2,), 80, 0.02, 20, 2.0, math.radians(60.0), 0.05, 0.1)


def _rows(planner: SeparationPlanner, nb_x_m: float):  # type: ignore[no-untyped-def]
    own = np.array([0.0, 0.0, 2.0])
    return planner.rows(
        0.0, own, np.array([3.0, 0.0, 2.0]), (2,), np.array([[nb_x_m, 0.0, 2.0]]),
        np.zeros((1, 3)), np.zeros(1), D, 1.0,
    )  # fmt: skip


def test_rows_bind_only_when_the_plan_lies_on_them() -> None:
    assert _rows(_planner(), -1.0).binding  # at the plane (d = 1 m): the plan lies on it
    assert not _rows(_planner(), -1.5).binding  # 0.5 m clear


def _solve(cfg: MpcConfig, nb_x_m: float) -> tuple[float, float]:
    """The vehicle at rest at the origin, its slot 3 m ahead (+x), one neighbour behind it on
    that line: (largest |Delta u| of the solution, the step's bound the MPC reports)."""
    mpc = FormationMpc(cfg, 1)
    ref = np.tile([3.0, 0.0, 2.0], (cfg.horizon_n, 1))
    xi = np.zeros(mpc.qp.Phi.shape[1])
    xi[-3:] = [0.0, 0.0, 2.0]
    rows = _rows(_planner(), nb_x_m)
    step = mpc.solve(xi, np.zeros(3), ref, np.full(3, -np.inf), np.full(3, np.inf), rows)
    return float(np.abs(step.delta_u).max()), mpc.delta_u_max_now_m_s2


def test_the_bound_is_raised_on_binding_steps_only() -> None:
    on = MpcConfig(separation_rule="halfspace", solver="daqp", separation_delta_u_max_m_s2=0.4)
    du, bound = _solve(on, -1.0)  # on the plane: the bound is 0.4, and the slot's pull takes it
    assert bound == 0.4 and 0.39 < du <= 0.4 + 1e-9
    du, bound = _solve(on, -8.0)  # far away: the slot pulls as hard, the bound stays 0.2
    assert bound == 0.2 and 0.19 < du <= 0.2 + 1e-9
    off = MpcConfig(separation_rule="halfspace", solver="daqp")
    du, bound = _solve(off, -1.0)
    assert bound == 0.2 and du <= 0.2 + 1e-9


def test_a_retreating_neighbour_is_predicted_where_it_is_along_the_line() -> None:
    """``separation_approach_only``: v - min(0, v.n) n, n from the neighbour to the vehicle."""
    from mavformation.core.separation import ellipsoid_scale
    from mavformation.core.separation_predict import approach_velocity

    rel = np.array([[2.0, 0.0, 0.0], [2.0, 0.0, 0.0], [0.0, -3.0, 5.0]])  # own - neighbour
    vel = np.array([[-0.5, 0.3, 0.1], [0.5, 0.3, 0.1], [0.2, 0.4, 0.0]])
    scale = ellipsoid_scale(np.array([[1.0, 1.0, 0.0], [1.0, 1.0, 0.0], [0.0, 1.0, 0.0]]))
    out = approach_velocity(rel, vel, scale)
    assert out[0].tolist() == [0.0, 0.3, 0.1]  # away (-x) dropped, across and up kept
    assert out[1].tolist() == [0.5, 0.3, 0.1]  # toward the vehicle: kept whole
    assert out[2].tolist() == [0.2, 0.0, 0.0]  # a slab's line is y alone: +y is away here
