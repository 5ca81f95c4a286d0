"""One vehicle's control step as the view sees it, from an agent's StepReport or a telemetry row.

Everything is in the scenario's ENU world frame; quaternions are (w, x, y, z), ``q_enu_flu``.
Fields the source cannot give are None (a telemetry row has no plan, no bands, no attitude).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import NDArray

from mavformation.core.frames import q_enu_flu_from_q_ned_frd
from mavformation.core.params import MpcConfig
from mavformation.core.thrust import attitude_from_input

if TYPE_CHECKING:  # the writer process does without the agent (osqp, scipy)
    from mavformation.agent.control import StepReport

F64 = NDArray[np.float64]


@dataclass(frozen=True)
class VehicleSample:
    vehicle_id: int
    t_s: float  # mission time
    pos_enu_m: F64  # (3,)
    ref_enu_m: F64  # (3,) r_d(k)
    thrust_n: float  # commanded |f|
    tilt_cmd_deg: float  # commanded tilt (angle of f from e3)
    q_cmd_enu_flu: F64 | None  # commanded attitude (36)-(38)
    q_enu_flu: F64 | None  # the vehicle's attitude, when known
    plan_enu_m: F64 | None  # (N, 3) Y_N
    safe_lo_enu_m: F64 | None  # (3,) merged collision bounds at k+1 (-inf: none)
    safe_hi_enu_m: F64 | None
    constrained_by: tuple[int, ...] = ()

    @property
    def tilt_deg(self) -> float | None:
        """The vehicle's tilt (angle between body z and world z), when its attitude is known."""
        return None if self.q_enu_flu is None else tilt_deg_of(self.q_enu_flu)


def tilt_deg_of(q_enu_flu: F64) -> float:
    """Angle between body z and world z [deg]: acos of R_33 = 1 - 2 (x^2 + y^2)."""
    _, x, y, _ = q_enu_flu
    return math.degrees(math.acos(max(-1.0, min(1.0, 1.0 - 2.0 * (x * x + y * y)))))


def _first_step(b: F64 | None) -> F64 | None:
    """The bounds of k+1: (3,) as given, or row 0 of the (N, 3) constant-velocity bounds."""
    if b is None:
        return None
    b = np.asarray(b, dtype=np.float64)
    return b if b.ndim == 1 else b[0]


def from_report(
    vehicle_id: int,
    r: StepReport,
    mpc: MpcConfig,
    q_enu_flu: F64 | None = None,
) -> VehicleSample:
    """A sample of an agent's step (``q_enu_flu``: the vehicle's measured attitude, if known)."""
    att = attitude_from_input(r.u_enu_m_s2, mpc.mass_kg, mpc.g_m_s2, mpc.heading_enu_rad)
    return VehicleSample(
        vehicle_id=vehicle_id,
        t_s=r.t_s,
        pos_enu_m=r.pos_enu_m,
        ref_enu_m=r.ref_enu_m,
        thrust_n=r.thrust_n,
        tilt_cmd_deg=r.tilt_deg,
        q_cmd_enu_flu=np.asarray(att.q_enu_flu, dtype=np.float64),
        q_enu_flu=q_enu_flu,
        plan_enu_m=r.predicted_y_enu_m,
        safe_lo_enu_m=_first_step(r.safe_lo_enu_m),
        safe_hi_enu_m=_first_step(r.safe_hi_enu_m),
        constrained_by=r.constrained_by,
    )


def attitude_from_ned(q_ned_frd: F64) -> F64:
    """A simulated airframe's attitude (q_ned_frd) as the view's q_enu_flu."""
    return q_enu_flu_from_q_ned_frd(q_ned_frd)
