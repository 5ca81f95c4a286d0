"""The simulated autopilot's own cascade position controller (PX4-like, much simplified).

Position P -> velocity PI -> acceleration -> thrust vector -> (q_ned_frd, thrust_norm).
Used by HOLD / TAKEOFF / LAND / failsafe and by the ArduPilot climb-rate thrust semantic.
Pure: standard library only; time enters only as ``dt_s``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from sim_vehicles.autopilot.rotations import Quat, Vec3, quat_from_body_z_and_yaw


@dataclass(frozen=True)
class PositionControlGains:
    """Gains and limits; units in the names."""

    pos_p_xy_1_s: float = 1.0
    pos_p_z_1_s: float = 1.2
    vel_p_xy_1_s: float = 2.5
    vel_i_xy_1_s2: float = 1.5
    vel_p_z_1_s: float = 5.0
    vel_i_z_1_s2: float = 2.5
    vel_max_xy_m_s: float = 2.0
    vel_max_up_m_s: float = 1.0
    vel_max_down_m_s: float = 0.7
    tilt_max_rad: float = math.radians(30.0)
    acc_int_max_m_s2: float = 4.0
    thrust_min_norm: float = 0.05


class PositionController:
    """Stateful (integrators) cascade controller; NED world frame, FRD body."""

    def __init__(
        self,
        mass_kg: float,
        g_m_s2: float,
        max_thrust_n: float,
        gains: PositionControlGains | None = None,
    ) -> None:
        self._m = mass_kg
        self._g = g_m_s2
        self._f_max = max_thrust_n
        self.gains = gains or PositionControlGains()
        self._int_ned_m_s2 = [0.0, 0.0, 0.0]

    def reset(self) -> None:
        """Clear the integrators (on mode entry from a non-controlled state)."""
        self._int_ned_m_s2 = [0.0, 0.0, 0.0]

    def velocity_setpoint(self, pos_sp_ned_m: Vec3, pos_ned_m: Vec3) -> Vec3:
        """P position loop with speed limits [m/s, NED]."""
        k = self.gains
        vx = k.pos_p_xy_1_s * (pos_sp_ned_m[0] - pos_ned_m[0])
        vy = k.pos_p_xy_1_s * (pos_sp_ned_m[1] - pos_ned_m[1])
        vz = k.pos_p_z_1_s * (pos_sp_ned_m[2] - pos_ned_m[2])
        vxy = math.hypot(vx, vy)
        if vxy > k.vel_max_xy_m_s:
            vx, vy = vx * k.vel_max_xy_m_s / vxy, vy * k.vel_max_xy_m_s / vxy
        vz = max(-k.vel_max_up_m_s, min(k.vel_max_down_m_s, vz))
        return vx, vy, vz

    def thrust_vector_n(
        self, vel_sp_ned_m_s: Vec3, vel_ned_m_s: Vec3, dt_s: float, use_xy: bool = True
    ) -> Vec3:
        """Velocity PI loop -> thrust force [N, NED] (z negative = up), tilt and magnitude
        limited. With ``use_xy`` False only the vertical loop runs (horizontal thrust 0)."""
        k = self.gains
        err = [vel_sp_ned_m_s[i] - vel_ned_m_s[i] for i in range(3)]
        kp = (k.vel_p_xy_1_s, k.vel_p_xy_1_s, k.vel_p_z_1_s)
        ki = (k.vel_i_xy_1_s2, k.vel_i_xy_1_s2, k.vel_i_z_1_s2)
        acc = [0.0, 0.0, 0.0]
        for i in range(3):
            if i < 2 and not use_xy:
                continue
            self._int_ned_m_s2[i] += ki[i] * err[i] * dt_s
            lim = k.acc_int_max_m_s2
            self._int_ned_m_s2[i] = max(-lim, min(lim, self._int_ned_m_s2[i]))
            acc[i] = kp[i] * err[i] + self._int_ned_m_s2[i]
        fx, fy, fz = self._m * acc[0], self._m * acc[1], self._m * (acc[2] - self._g)
        # keep at least the minimum thrust upward
        fz = min(fz, -k.thrust_min_norm * self._f_max)
        # tilt limit: |f_xy| <= tan(tilt_max) * |fz|
        fxy = math.hypot(fx, fy)
        fxy_max = math.tan(k.tilt_max_rad) * -fz
        if fxy > fxy_max:
            fx, fy = fx * fxy_max / fxy, fy * fxy_max / fxy
        # magnitude limit: keep vertical priority
        mag = math.sqrt(fx * fx + fy * fy + fz * fz)
        if mag > self._f_max:
            if -fz >= self._f_max:
                fx, fy, fz = 0.0, 0.0, -self._f_max
            else:
                scale = math.sqrt(self._f_max**2 - fz * fz) / max(math.hypot(fx, fy), 1e-12)
                fx, fy = fx * scale, fy * scale
        return fx, fy, fz

    def attitude_thrust(self, f_ned_n: Vec3, yaw_rad: float) -> tuple[Quat, float]:
        """Thrust force [N, NED] and heading -> (q_ned_frd, thrust_norm in 0..1)."""
        mag = math.sqrt(f_ned_n[0] ** 2 + f_ned_n[1] ** 2 + f_ned_n[2] ** 2)
        z_b = (-f_ned_n[0] / mag, -f_ned_n[1] / mag, -f_ned_n[2] / mag)
        return quat_from_body_z_and_yaw(z_b, yaw_rad), min(1.0, mag / self._f_max)

    def position_step(
        self,
        pos_sp_ned_m: Vec3,
        pos_ned_m: Vec3,
        vel_ned_m_s: Vec3,
        yaw_sp_rad: float,
        dt_s: float,
        vel_ff_ned_m_s: Vec3 = (0.0, 0.0, 0.0),
    ) -> tuple[Quat, float]:
        """One full cascade step -> (q_ned_frd, thrust_norm)."""
        v = self.velocity_setpoint(pos_sp_ned_m, pos_ned_m)
        v_sp = (v[0] + vel_ff_ned_m_s[0], v[1] + vel_ff_ned_m_s[1], v[2] + vel_ff_ned_m_s[2])
        return self.attitude_thrust(self.thrust_vector_n(v_sp, vel_ned_m_s, dt_s), yaw_sp_rad)
