"""The vehicle's inner loop as the MPC models it: presets, and the observer of its states.

The model (mavformation/core/model.py): per ENU axis a first-order lag tau_s from the commanded
acceleration u to the realised one, and a pure delay of d control steps. The MPC's augmented
state holds the lagged accelerations and the delayed commands; neither is measured. They follow
from the agent's own commands through the model's own Ad, Bd (:class:`InnerLoopObserver`), so
the observer is exact for the model.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from mavformation.core.model import lagged_model

F64 = NDArray[np.float64]
Triple = tuple[float, float, float]


@dataclass(frozen=True)
class InnerLoopPreset:
    """An inner loop and the MPC settings re-derived for it (docs/mpc.md, "Weights")."""

    tau_s: Triple  # first-order lag per ENU axis (x, y, z), s
    delay_s: float  # pure delay, s (rounded to control steps)
    rho: float  # input-increment weight R = rho I (35): the smallest with the margins below
    delta_u_max_m_s2: float  # bound on |Delta u| per step, 0 = off
    velocity_from_position_tau_s: float = 0.0  # core/state_filter.py; 0 = the vehicle's r, v
    disturbance_observer_tau_s: float = 0.0  # core/disturbance.py; 0 = off

    def delay_steps(self, ts_s: float) -> int:
        return int(round(self.delay_s / ts_s))


# The one table of inner loops, `[controller] inner_loop = "..."`; it fills the four settings
# where the scenario does not set them (docs/mpc.md, "Weights and the Delta u bound").
# rho: the smallest of 0.01, 0.03, 0.1, 0.3, 1 whose small-signal loop keeps a delay margin of
#   >= 3 steps, is stable against a second-order loop of the same time constant (zeta 0.7, 0.9)
#   and against every split of the measured lag into tau and delay (tools/lag_margins.py).
# delta_u_max: off: the lag itself keeps the realised tilt rate <= 2 tan(phi_max) / tau_total,
#   below the autopilot's rate limit (PX4 MC_ROLLRATE_MAX 220 deg/s) for tau_total >= 0.09 s.
# ideal: our sim_vehicles' loop (60 rad/s, 10 ms motors, measured bandwidth 79 rad/s,
#   docs/inner_loop.md) taken as instantaneous: the paper's model and the defaults.
# px4: PX4 release/1.18 SIH, MC_ROLL_P = MC_PITCH_P = 4, measured with `mavformation identify`'s
#   doublets (`tools/real_autopilots.py measure`, docs/real_autopilots.md, "Inner loops measured"):
#   roll/pitch command -> acceleration tau + d = 0.255 s (0.24-0.27) from PX4's time-stamped
#   attitude, split tau 0.10-0.15 s + d 0.11-0.16 s; thrust tau 0.025-0.05 s (SIH_T_TAU 0.05)
#   plus a delay not established (0.10-0.15 s). One delay serves every axis: tau 0.12 s + 7 steps
#   (0.14 s) laterally, the middle of the split, stable at both of its ends and at 0.26 s + 0;
#   0.05 s + 7 steps on z. EKF2's velocity wanders off the truth by 0.1-0.3 m/s at 0.3-2 Hz in
#   flight while its position follows the true velocity to ~0.05 m/s (docs/real_autopilots.md,
#   "What the agent sees"): v is observed from the position, T = the lateral tau + d (0.26 s):
#   nothing unexplained can be answered faster than that by this vehicle. EKF2's tilt error
#   (docs/real_autopilots_ekf.md) is an unseen acceleration: the disturbance observer estimates
#   it (replacing that velocity filter), T = 0.1 s: on PX4 SIH's fig8 slot the lowest sway and
#   error of T = 0.05, 0.1, 0.2, 0.3 s and off, two flights each (docs/real_autopilots.md;
#   0.05 s turns EKF2's position noise into the command), and better than off offline on the
#   px4 profile's paper figures (docs/mpc.md, "Offset-free: the disturbance observer").
# arducopter: ArduCopter SITL, GUIDED_NOGPS, thrust as thrust: attitude ~0.14 s late,
#   ATC_INPUT_TC 0.15 (docs/real_autopilots.md); z: no lag.
INNER_LOOP_PRESETS: dict[str, InnerLoopPreset] = {
    "ideal": InnerLoopPreset((0.0, 0.0, 0.0), 0.0, 0.01, 0.2),  # the paper's, MpcConfig's defaults
    "px4": InnerLoopPreset((0.12, 0.12, 0.05), 0.14, 0.3, 0.0, 0.26, 0.1),
    "arducopter": InnerLoopPreset((0.14, 0.14, 0.0), 0.0, 0.1, 0.0),
}


class InnerLoopObserver:
    """z = [lagged accelerations; u(k-d) .. u(k-1)], the part of the augmented x beyond
    [r v], propagated with the model: z(k+1) = Ad_zz z(k) + Bd_z u(k) (Ad_zr = 0: the inner loop
    does not depend on position or velocity). Starts at hover (z = 0, as u*(-1) = 0).

    Per step: ``increment()`` gives z(k) - z(k-1) for xi(k) of (23); ``advance(u)`` records the
    command u(k) as sent. ``hold(g, u)`` advances g steps with u held (steps the agent missed, in
    which the vehicle kept flying its last command).
    """

    def __init__(self, ts_s: float, tau_s: Triple, delay_steps: int) -> None:
        Ad, Bd, _ = lagged_model(ts_s, tau_s, delay_steps)
        self._A = np.ascontiguousarray(Ad[6:, 6:])
        self._B = np.ascontiguousarray(Bd[6:, :])
        assert not Ad[6:, :6].any(), "inner-loop states must not depend on r, v"
        self._z = np.zeros(self._A.shape[0])
        self._z_prev = np.zeros(self._A.shape[0])

    @property
    def size(self) -> int:
        """Number of inner-loop states (0 for the paper's model)."""
        return int(self._z.shape[0])

    def state(self) -> F64:
        """z(k), read-only copy."""
        return self._z.copy()

    def previous(self) -> F64:
        """z(k-1), read-only copy."""
        return self._z_prev.copy()

    def increment(self) -> F64:
        """z(k) - z(k-1), the inner-loop part of Delta x(k) in (23)."""
        return self._z - self._z_prev

    def advance(self, u_enu_m_s2: F64) -> None:
        """z(k+1) from z(k) and the command u(k) sent at step k."""
        if self.size == 0:
            return
        self._z_prev = self._z
        self._z = self._A @ self._z + self._B @ u_enu_m_s2

    def hold(self, steps: int, u_enu_m_s2: F64) -> None:
        for _ in range(steps):
            self.advance(u_enu_m_s2)
