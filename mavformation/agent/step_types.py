"""What one control step of ``agent.control.FormationAgent`` hands on: its report, and the step
between ``begin`` and ``finish`` (the QP's data, solved alone or with a swarm's)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from mavformation.agent.ports import OwnState
from mavformation.core.mpc import SolveStatus
from mavformation.core.separation import SeparationRows

F64 = NDArray[np.float64]

__all__ = ["PendingStep", "StepReport"]


@dataclass(frozen=True)
class StepReport:
    t_s: float
    pos_enu_m: F64
    vel_enu_m_s: F64
    ref_enu_m: F64
    u_enu_m_s2: F64
    thrust_n: float
    tilt_deg: float
    status: SolveStatus
    iterations: int
    solve_time_us: float
    max_violation_m: float
    rescued: bool  # OSQP stopped early; the rescue solver's exact solution was flown
    fallback: bool  # the command is the failure policy's, not this step's solution
    saturated: bool  # the last-line saturation changed the command
    constrained_by: tuple[int, ...]  # neighbours whose rows were in this step's QP
    stale: tuple[int, ...]
    missing: tuple[int, ...]
    # For the view (mavformation/view): Y_N of (27) as planned this step, (N, 3) ENU m, and the
    # merged collision bounds the QP kept, (3,) or (N, 3) ENU m (+-inf: no row on that axis).
    predicted_y_enu_m: F64 | None = None
    safe_lo_enu_m: F64 | None = None
    safe_hi_enu_m: F64 | None = None


@dataclass(frozen=True, slots=True)
class PendingStep:
    """A step between ``FormationAgent.begin`` and ``finish``: its QP's data and what the report
    needs of it."""

    own: OwnState
    xi: F64  # (23)
    u_prev_enu_m_s2: F64
    ref_enu_m: F64  # (N, 3) [r_d]_N (steered by the deadlock rule when it acts)
    ref_now_enu_m: F64  # r_d(k)
    safe_lo_enu_m: F64
    safe_hi_enu_m: F64
    separation: SeparationRows | None
    ids: tuple[int, ...]
    stale: tuple[int, ...]
    missing: tuple[int, ...]

    def qp_args(self) -> tuple[F64, F64, F64, F64, F64, SeparationRows | None]:
        """The arguments of ``FormationMpc.solve``."""
        return (
            self.xi, self.u_prev_enu_m_s2, self.ref_enu_m, self.safe_lo_enu_m,
            self.safe_hi_enu_m, self.separation,
        )  # fmt: skip
