"""Virtual structure of eqs (39)-(42): the structure's trajectory plus per-vehicle offsets.

Offsets are in the structure's frame (x along its direction of travel, y to its left, z up), so a
structure that turns keeps its shape; with the paper's straight line along +x this is exactly
r_d^(i)(t) = r_d(t) + rho_d^(i).
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from mavformation.core.params import Formation

F64 = NDArray[np.float64]


class VirtualStructure:
    def __init__(self, formation: Formation) -> None:
        self._traj = formation.trajectory
        self._offsets = {
            s.vehicle_id: np.asarray(s.offset_m, dtype=np.float64) for s in formation.slots
        }

    @property
    def vehicle_ids(self) -> tuple[int, ...]:
        return tuple(sorted(self._offsets))

    def pose(self, t_s: F64) -> tuple[F64, F64]:
        """Structure position (len(t) x 3, ENU m) and heading (len(t), rad) at times t_s."""
        tr = self._traj
        t = np.atleast_1d(np.asarray(t_s, dtype=np.float64))
        turning = tr.yaw_rate_rad_s != 0.0
        t_turn = np.maximum(t - tr.turn_start_s, 0.0) if turning else np.zeros_like(t)
        t_line = t - t_turn  # time on the straight leg
        psi0 = tr.heading0_enu_rad
        psi = psi0 + tr.yaw_rate_rad_s * t_turn
        pos = np.empty((t.size, 3))
        pos[:, 0] = tr.speed_m_s * math.cos(psi0) * t_line
        pos[:, 1] = tr.speed_m_s * math.sin(psi0) * t_line
        if turning:  # integral of speed [cos psi, sin psi] at a constant rate
            k = tr.speed_m_s / tr.yaw_rate_rad_s
            pos[:, 0] += k * (np.sin(psi) - math.sin(psi0))
            pos[:, 1] += -k * (np.cos(psi) - math.cos(psi0))
        pos[:, 2] = tr.climb_rate_m_s * t
        pos += np.asarray(tr.origin_enu_m)
        return pos, psi

    def reference_enu_m(self, vehicle_id: int, t_s: F64) -> F64:
        """r_d^(i)(t) = r_d(t) + R_z(psi(t)) rho^(i) (39)-(42), shape (len(t), 3)."""
        pos, psi = self.pose(t_s)
        rho = self._offsets[vehicle_id]
        c, s = np.cos(psi), np.sin(psi)
        out = pos.copy()
        out[:, 0] += c * rho[0] - s * rho[1]
        out[:, 1] += s * rho[0] + c * rho[1]
        out[:, 2] += rho[2]
        return out
