"""Virtual structure of eqs (39)-(42): the structure's trajectory plus per-vehicle offsets.

Offsets are in the structure's frame (x along its direction of travel, y to its left, z up), so a
structure that turns keeps its shape; with the paper's straight line along +x this is exactly
r_d^(i)(t) = r_d(t) + rho_d^(i).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from mavformation.core.params import Formation

F64 = NDArray[np.float64]


@dataclass(frozen=True)
class LegStatus:
    """This agent's current leg (0-based) and whether it has settled in it (latched)."""

    index: int = 0
    settled: bool = False


_ONE_LEG = LegStatus()


class VirtualStructure:
    """One formation for the whole flight; ``status``/``observe`` are those of
    core.leg_reference.LegReference for a flight of one leg that never changes."""

    def __init__(self, formation: Formation) -> None:
        self._traj = formation.trajectory
        self._offsets = {
            s.vehicle_id: np.asarray(s.offset_m, dtype=np.float64) for s in formation.slots
        }
        self._offsets_f = {k: tuple(v.tolist()) for k, v in self._offsets.items()}
        c0, s0 = (
            math.cos(formation.trajectory.heading0_enu_rad),
            math.sin(formation.trajectory.heading0_enu_rad),
        )
        # R_z(psi0) rho^(i) of the straight leg, per vehicle (reference_enu_m)
        self._line_offsets = {
            k: np.array((c0 * r0 - s0 * r1, s0 * r0 + c0 * r1, r2))
            for k, (r0, r1, r2) in self._offsets_f.items()
        }
        tr = self._traj
        self._origin = np.asarray(tr.origin_enu_m, dtype=np.float64)
        self._pose_last: tuple[bytes, tuple[F64, F64, F64, F64]] | None = None
        psi0 = tr.heading0_enu_rad
        # d/dt of the straight leg: speed [cos psi0, sin psi0] and the climb rate
        self._line_vel_row = np.array(
            [tr.speed_m_s * math.cos(psi0), tr.speed_m_s * math.sin(psi0), tr.climb_rate_m_s]
        )

    @property
    def vehicle_ids(self) -> tuple[int, ...]:
        return tuple(sorted(self._offsets))

    def status(self) -> LegStatus:
        """Leg 0, never settled (there is no next leg to settle for)."""
        return _ONE_LEG

    def observe(self, t_s: float, pos_enu_m: F64, peers: Mapping[int, object]) -> None:
        """No leg to advance."""

    def pose(self, t_s: F64) -> tuple[F64, F64]:
        """Structure position (len(t) x 3, ENU m) and heading (len(t), rad) at times t_s."""
        pos, psi, _, _ = self._pose(np.atleast_1d(np.asarray(t_s, dtype=np.float64)))
        return pos, psi.copy()

    def _pose(self, t: F64) -> tuple[F64, F64, F64, F64]:
        """pose() and cos psi, sin psi (computed once for the turn and the offsets); the last
        times' pose is kept, as every vehicle of a swarm asks for the same horizon in a step
        (a fresh position array each call: the caller adds its offsets to it)."""
        key = t.tobytes()
        hit = self._pose_last
        if hit is None or hit[0] != key:
            hit = self._pose_last = (key, self._pose_of(t))
        pos, psi, c, s = hit[1]
        return pos.copy(), psi, c, s

    def _pose_of(self, t: F64) -> tuple[F64, F64, F64, F64]:
        tr = self._traj
        turning = tr.yaw_rate_rad_s != 0.0
        t_turn = np.maximum(t - tr.turn_start_s, 0.0) if turning else np.zeros_like(t)
        t_line = t - t_turn  # time on the straight leg
        psi0 = tr.heading0_enu_rad
        psi = psi0 + tr.yaw_rate_rad_s * t_turn
        c, s = np.cos(psi), np.sin(psi)
        pos = np.empty((t.size, 3))
        pos[:, 0] = tr.speed_m_s * math.cos(psi0) * t_line
        pos[:, 1] = tr.speed_m_s * math.sin(psi0) * t_line
        if turning:  # integral of speed [cos psi, sin psi] at a constant rate
            k = tr.speed_m_s / tr.yaw_rate_rad_s
            pos[:, 0] += k * (s - math.sin(psi0))
            pos[:, 1] += -k * (c - math.cos(psi0))
        pos[:, 2] = tr.climb_rate_m_s * t
        pos += self._origin
        return pos, psi, c, s

    def reference_enu_m(self, vehicle_id: int, t_s: F64) -> F64:
        """r_d^(i)(t) = r_d(t) + R_z(psi(t)) rho^(i) (39)-(42), shape (len(t), 3)."""
        tr = self._traj
        t = np.asarray(t_s, dtype=np.float64)
        if t.ndim == 0:
            t = t.reshape(1)
        if tr.yaw_rate_rad_s == 0.0 or t.max() <= tr.turn_start_s:
            # The straight leg (psi = psi0 at every t): the same sums as below on one row of
            # velocities and one of offsets, without the per-element trigonometry.
            out: F64 = t[:, None] * self._line_vel_row
            out += self._origin
            out += self._line_offsets[vehicle_id]
            return out
        r0, r1, r2 = self._offsets_f[vehicle_id]
        out, _, c_arr, s_arr = self._pose(t)
        out[:, 0] += c_arr * r0 - s_arr * r1
        out[:, 1] += s_arr * r0 + c_arr * r1
        out[:, 2] += r2
        return out
