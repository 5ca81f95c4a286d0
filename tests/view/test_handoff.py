"""The hand-off's packing: a step packed into a ring block and read back by the writer is the
sample the view made of the StepReport itself (samples.from_report)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from mavformation.agent.control import StepReport
from mavformation.core.frames import q_enu_flu_from_q_ned_frd
from mavformation.core.mpc import SolveStatus
from mavformation.scenario.load import load_scenario
from mavformation.view import handoff as H
from mavformation.view.samples import from_report
from mavformation.view.writer import from_block

ROOT = Path(__file__).resolve().parents[2]
SC = load_scenario(ROOT / "tools" / "scenarios" / "paper_fig11.toml")
N = SC.controller.horizon_n


def _report(
    rng: np.random.Generator, *, plan: bool, bounds: str, con: tuple[int, ...]
) -> StepReport:
    lo = hi = None
    if bounds == "first":
        lo, hi = np.array([-np.inf, 0.3, -1.0]), np.array([np.inf, 2.0, np.inf])
    elif bounds == "horizon":  # constant-velocity bounds: (N, 3), the view keeps row k+1
        lo, hi = rng.normal(size=(N, 3)) - 5.0, rng.normal(size=(N, 3)) + 5.0
    return StepReport(
        t_s=1.24, pos_enu_m=rng.normal(size=3), vel_enu_m_s=rng.normal(size=3),
        ref_enu_m=rng.normal(size=3), u_enu_m_s2=rng.normal(size=3), thrust_n=10.2,
        tilt_deg=4.5, status=SolveStatus.SOLVED, iterations=3, solve_time_us=80.0,
        max_violation_m=0.0, rescued=False, fallback=False, saturated=False,
        constrained_by=con, stale=(), missing=(),
        predicted_y_enu_m=rng.normal(size=(N, 3)) if plan else None,
        safe_lo_enu_m=lo, safe_hi_enu_m=hi,
    )  # fmt: skip


def _same(a: object, b: object) -> None:
    for name in a.__dataclass_fields__:  # type: ignore[attr-defined]
        x, y = getattr(a, name), getattr(b, name)
        if x is None or y is None:
            assert x is None and y is None, name
        elif isinstance(x, np.ndarray):
            np.testing.assert_array_equal(x, y, err_msg=name)
        else:
            assert x == y, name


@pytest.mark.parametrize("plan", [True, False])
@pytest.mark.parametrize("bounds", ["none", "first", "horizon"])
@pytest.mark.parametrize("con", [(), (2,), (1, 3)])
def test_a_packed_block_reads_back_as_the_reports_sample(plan, bounds, con):
    rng = np.random.default_rng(7)
    lay = H.Layout(N, len(SC.vehicles), blocks=1, others=2)
    row = np.full(lay.slot_len, np.nan)  # a reused slot: stale values must not leak through
    view = H.BlockView(lay.block(row, 0), lay)
    r = _report(rng, plan=plan, bounds=bounds, con=con)
    q_ned = np.array([0.98, 0.1, -0.15, 0.05])
    q_ned /= np.linalg.norm(q_ned)
    view.pack(2, r, q_ned, H.Q_NED_FRD)
    _same(from_block(lay.block(row, 0), lay, SC.controller),
          from_report(2, r, SC.controller, q_enu_flu_from_q_ned_frd(q_ned)))  # fmt: skip
    view.pack(2, r, None, H.Q_ENU_FLU)  # the attitude unknown
    _same(from_block(lay.block(row, 0), lay, SC.controller), from_report(2, r, SC.controller))
