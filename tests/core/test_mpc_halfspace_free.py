"""The half-space rule's unconstrained shortcut on DAQP (core/mpc_batch.py, ``_keeps_rows``):
where the unconstrained point keeps every row, it is taken without the solver, and it is DAQP's
own answer bit for bit; where a row binds, DAQP solves."""

from __future__ import annotations

import numpy as np
import pytest

from mavformation.core.mpc import FormationMpc
from mavformation.core.params import MpcConfig
from mavformation.core.separation import SeparationPlanner

D_M = np.array([[1.0, 1.0, 0.0]])


def _cfg() -> MpcConfig:
    return MpcConfig(solver="daqp", separation_rule="halfspace", separation_rows_per_neighbour=10)


def _fly(offset_m: tuple[float, float], nb_east_m: float, steps: int = 4) -> list[bool]:
    """A vehicle near its reference (``offset_m`` east, north of it) beside a neighbour held
    ``nb_east_m`` east of the reference; per step, whether DAQP was skipped. Every step's
    Delta U is checked against DAQP's own solve of the same q, l, u."""
    cfg = _cfg()
    n = cfg.horizon_n
    mpc = FormationMpc(cfg, separation_neighbours=1)
    planner = SeparationPlanner((7,), n, cfg.ts_s, 10, 2.0, 1.0, 0.05, 0.1)
    ref = np.tile([0.0, 0.0, 2.0], (n, 1))
    own = np.array([offset_m[0], offset_m[1], 2.0])
    xi = np.concatenate([np.zeros(6), own])
    nb = np.array([[nb_east_m, 0.0, 2.0]])
    lo, hi = np.full(3, -np.inf), np.full(3, np.inf)
    skipped = []
    for _ in range(steps):
        rows = planner.rows(
            0.0, own, ref[0], (7,), nb, np.zeros((1, 3)), np.zeros(1), D_M, 1.0
        )  # fmt: skip
        step = mpc.solve(xi, np.zeros(3), ref, lo, hi, rows)
        one = mpc._one  # noqa: SLF001 (white-box: the step's q, l, u as the solver got them)
        assert one is not None
        again = mpc.backend.solve(one._q[0], one._l[0], one._u[0])  # noqa: SLF001
        assert again.x is not None
        nu = 3 * cfg.control_horizon_m
        assert np.array_equal(step.delta_u, np.dot(mpc.qp.W, again.x[:nu]))
        skipped.append(step.iterations == 0)
        planner.remember_plan(step.predicted_y_enu_m)
    return skipped


@pytest.mark.parametrize("offset_m", [(0.0, 0.001), (0.01, -0.004), (-0.003, 0.002)])
def test_no_binding_row_skips_daqp_with_its_bits(offset_m: tuple[float, float]) -> None:
    """The neighbour 6 m away: no row binds, DAQP is skipped, and its answer is the same."""
    assert all(_fly(offset_m, nb_east_m=6.0))


def test_a_binding_row_still_goes_to_daqp() -> None:
    """The vehicle 1.5 m west of its slot behind a neighbour 0.5 m east of it: its rows bind,
    DAQP solves (and the answer is checked against DAQP's own, as above)."""
    assert not any(_fly((-1.5, 0.0), nb_east_m=-1.0))
