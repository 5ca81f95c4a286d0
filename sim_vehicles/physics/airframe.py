"""One simulated multirotor with its closed inner loop: the plant the autopilot drives.

Each ``step`` runs, at every physics substep: attitude PD (or body-rate P) law -> mixer ->
first-order motor lag -> RK4 of the rigid body. Frames: world NED, body FRD; see dynamics.

Ground: a horizontal plane at ``z_ned = ground_z_ned_m`` (``None`` = no ground). The vehicle
cannot sink below it: when a substep ends at or below the plane the vehicle is put on it,
level (yaw kept), with zero velocity and body rate (a perfectly inelastic touchdown). While
resting it does not move or slide; it lifts off in the first substep where thrust plus the
vertical disturbance exceed its weight. Resting specific force is (0, 0, -g) (the ground carries
the weight), as an accelerometer would read.

Deterministic: no randomness and no clock; the same inputs give bitwise-identical outputs.
Pure: imports only numpy and the standard library.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
from numpy.typing import ArrayLike, NDArray

from sim_vehicles.physics.attitude_control import (
    AttitudeThrustCmd,
    Command,
    RatesThrustCmd,
    control_consts,
    mix_rotors,
    mix_rotors_many,
    pd_torque_kernel,
    pd_torque_kernel_many,
    rate_torque_kernel,
)
from sim_vehicles.physics.dynamics import (
    RigidBodyState,
    plant_consts,
    plant_inputs,
    rk4_kernel,
    rotor_force_torque,
)
from sim_vehicles.physics.inner_loops import InnerLoop, Px4InnerLoop
from sim_vehicles.physics.params import VehicleParams


def finite_vec3(name: str, value: ArrayLike) -> tuple[float, float, float]:
    if isinstance(value, np.ndarray) and value.shape == (3,):
        value = value.tolist()
    if isinstance(value, tuple | list) and len(value) == 3:  # fast path, no numpy
        try:
            x, y, z = float(value[0]), float(value[1]), float(value[2])
        except (TypeError, ValueError):
            raise ValueError(f"{name}: must be 3 finite numbers, got {value!r}") from None
        if math.isfinite(x) and math.isfinite(y) and math.isfinite(z):
            return x, y, z
        raise ValueError(f"{name}: must be 3 finite numbers, got {value!r}")
    arr = np.asarray(value, dtype=np.float64)
    if arr.shape != (3,) or not np.all(np.isfinite(arr)):
        raise ValueError(f"{name}: must be 3 finite numbers, got {value!r}")
    return float(arr[0]), float(arr[1]), float(arr[2])


def _readonly(values: list[float]) -> NDArray[np.float64]:
    arr = np.array(values, dtype=np.float64)
    arr.flags.writeable = False
    return arr


class Airframe:
    """Rigid body + rotors + inner attitude loop of one vehicle (see module docstring)."""

    params: VehicleParams
    t_s: float
    """Simulated time since construction [s]; ``reset`` does not rewind it."""
    ground_z_ned_m: float | None
    """Height of the ground plane, NED z [m] (z down: the vehicle flies at z < ground_z)."""
    _s: list[float]  # 13-state, see dynamics
    _w: list[float]  # actual rotor speeds [rad/s]
    _on_ground: bool
    _accel: tuple[float, float, float]
    _state: RigidBodyState | None

    def __init__(
        self,
        params: VehicleParams,
        pos_ned_m: ArrayLike = (0.0, 0.0, 0.0),
        yaw_rad: float = 0.0,
        vel_ned_m_s: ArrayLike = (0.0, 0.0, 0.0),
        *,
        ground_z_ned_m: float | None = 0.0,
        inner_loop: InnerLoop | None = None,
        angular_damping_n_m_s: float = 0.0,
    ) -> None:
        """Start level with heading ``yaw_rad`` [rad] and rotors at hover speed, at t_s = 0.

        A vehicle above the ground hovers; one placed exactly on it rests there (its velocity
        must then be zero). Positions below the ground are refused.
        ``inner_loop`` (sim_vehicles.physics.inner_loops, a realistic profile) replaces the PD loop
        and mixer: it sets each rotor's thrust fraction u = (w / w_max)^2, lagged by
        motor_time_constant_s; ``angular_damping_n_m_s`` adds the torque -c omega (PX4 SIH).
        """
        if not (math.isfinite(angular_damping_n_m_s) and angular_damping_n_m_s >= 0.0):
            raise ValueError(
                f"angular_damping_n_m_s: must be finite and >= 0, got {angular_damping_n_m_s!r}"
            )
        self.inner_loop = inner_loop
        self.angular_damping_n_m_s = angular_damping_n_m_s
        if ground_z_ned_m is not None and not math.isfinite(ground_z_ned_m):
            raise ValueError(f"ground_z_ned_m: must be finite or None, got {ground_z_ned_m!r}")
        self.params = params
        self.ground_z_ned_m = ground_z_ned_m
        self.t_s = 0.0
        self._pc = plant_consts(params)
        self._cc = control_consts(params)
        h = params.physics_dt_s
        self._alpha = self._lag_factor(h)
        self._place(pos_ned_m, yaw_rad, vel_ned_m_s, params.hover_rotor_speed_rad_s)
        if self._on_ground and any(v != 0.0 for v in self._s[3:6]):
            raise ValueError(
                "vel_ned_m_s: must be zero for a vehicle starting on the ground, "
                f"got {vel_ned_m_s!r}"
            )

    # ------------------------------------------------------------------ state access
    @property
    def state(self) -> RigidBodyState:
        """Current state (read-only arrays; a new snapshot after each step)."""
        if self._state is None:
            s = self._s
            self._state = RigidBodyState(
                pos_ned_m=_readonly(s[0:3]),
                vel_ned_m_s=_readonly(s[3:6]),
                q_ned_frd=_readonly(s[6:10]),
                omega_frd_rad_s=_readonly(s[10:13]),
                rotor_speed_rad_s=_readonly(self._w),
            )
        return self._state

    @property
    def pos_vel_ned(self) -> tuple[float, float, float, float, float, float]:
        """(pos_ned_m, vel_ned_m_s) as 6 floats: ``state`` without building its arrays."""
        s = self._s
        return (s[0], s[1], s[2], s[3], s[4], s[5])

    @property
    def reported_pos_vel_ned(self) -> tuple[float, float, float, float, float, float]:
        """``pos_vel_ned`` as the estimator reports it: the px4 profile's EKF2 position error and
        its rate added where on (px4_estimator.PositionError), else the truth."""
        s = self._s
        err = self.inner_loop.position_error if isinstance(self.inner_loop, Px4InnerLoop) else None
        if err is None or not err.enabled:
            return (s[0], s[1], s[2], s[3], s[4], s[5])
        (n, e), (vn, ve) = err.n_e_m(), err.rate_n_e_m_s()
        return (s[0] + n, s[1] + e, s[2], s[3] + vn, s[4] + ve, s[5])

    @property
    def accel_ned_m_s2(self) -> NDArray[np.float64]:
        """Specific force (acceleration minus gravity) at the end of the last step, world NED
        [m/s^2], shape (3,): (0, 0, -g) in hover or at rest; what an accelerometer measures."""
        return _readonly(list(self._accel))

    @property
    def on_ground(self) -> bool:
        """True while resting on the ground plane."""
        return self._on_ground

    # ------------------------------------------------------------------ setup
    def _lag_factor(self, h: float) -> float:
        tau = self.params.motor_time_constant_s
        return 1.0 if tau == 0.0 else -math.expm1(-h / tau)

    def _place(
        self, pos_ned_m: ArrayLike, yaw_rad: float, vel_ned_m_s: ArrayLike, rotor_rad_s: float
    ) -> None:
        px, py, pz = finite_vec3("pos_ned_m", pos_ned_m)
        vx, vy, vz = finite_vec3("vel_ned_m_s", vel_ned_m_s)
        if not math.isfinite(yaw_rad):
            raise ValueError(f"yaw_rad: must be finite, got {yaw_rad!r}")
        gz = self.ground_z_ned_m
        if gz is not None and pz > gz:
            raise ValueError(f"pos_ned_m: z = {pz!r} is below the ground plane z = {gz!r} (NED)")
        c, s = math.cos(0.5 * yaw_rad), math.sin(0.5 * yaw_rad)
        self._s = [px, py, pz, vx, vy, vz, c, 0.0, 0.0, s, 0.0, 0.0, 0.0]
        self._w = [rotor_rad_s] * 4
        self._u = [(rotor_rad_s / self.params.rotor_speed_max_rad_s) ** 2] * 4
        if self.inner_loop is not None:
            self.inner_loop.reset((c, 0.0, 0.0, s), self._u[0])
        self._on_ground = gz is not None and pz == gz
        self._accel = (0.0, 0.0, -self.params.g_m_s2)
        self._state = None

    def reset(self, pos_ned_m: ArrayLike, yaw_rad: float = 0.0, on_ground: bool = False) -> None:
        """Put the vehicle at ``pos_ned_m`` [m, NED], level, heading ``yaw_rad``, at rest.

        ``on_ground=False``: hovering, rotors at hover speed (z must not be below the ground;
        exactly on it, the vehicle rests there).
        ``on_ground=True``: resting on the ground plane below (x, y), rotors at minimum speed;
        the z of ``pos_ned_m`` is replaced by ``ground_z_ned_m``. ``t_s`` keeps running.
        """
        if on_ground:
            gz = self.ground_z_ned_m
            if gz is None:
                raise ValueError(
                    "on_ground: this Airframe has no ground plane (ground_z_ned_m=None)"
                )
            px, py, _ = finite_vec3("pos_ned_m", pos_ned_m)
            self._place((px, py, gz), yaw_rad, (0.0, 0.0, 0.0), self.params.rotor_speed_min_rad_s)
        else:
            hover = self.params.hover_rotor_speed_rad_s
            self._place(pos_ned_m, yaw_rad, (0.0, 0.0, 0.0), hover)

    # ------------------------------------------------------------------ simulation
    def step(
        self,
        cmd: Command,
        dt_s: float,
        force_dist_ned_n: ArrayLike = (0.0, 0.0, 0.0),
        *,
        new_setpoint: bool = True,
    ) -> None:
        """Advance by ``dt_s`` [s] under ``cmd`` and an external force [N, NED] held over the step.

        Uses substeps of ``params.physics_dt_s``, the last one shortened to end exactly at
        ``dt_s``; ``dt_s = 0`` does nothing. ``new_setpoint``: ``cmd`` arrived at the start of
        this step (a profile's inner loop may act on arrivals: PX4's reference model); False
        holds the last one, as between two setpoints of a slower stream.
        """
        if not (math.isfinite(dt_s) and dt_s >= 0.0):
            raise ValueError(f"dt_s: must be finite and >= 0, got {dt_s!r}")
        if dt_s == 0.0:
            return
        fd = finite_vec3("force_dist_ned_n", force_dist_ned_n)
        ref: Sequence[float]
        if isinstance(cmd, AttitudeThrustCmd):
            attitude, ref = True, cmd.q_ned_frd
        elif isinstance(cmd, RatesThrustCmd):
            attitude, ref = False, cmd.rates_frd_rad_s
        else:
            raise TypeError(f"cmd: expected AttitudeThrustCmd or RatesThrustCmd, got {cmd!r}")
        if self.inner_loop is not None:
            if new_setpoint:
                self.inner_loop.setpoint(ref, attitude)
            self._step_profile(self.inner_loop, attitude, ref, cmd.thrust_norm, dt_s, fd)
            return
        pc, cc = self._pc, self._cc
        thrust_cmd_n = cmd.thrust_norm * cc.max_thrust_n
        h = self.params.physics_dt_s
        n = max(1, round(dt_s / h))
        last = h
        if abs(dt_s - n * h) > 1e-9 * h:  # not a multiple of h: shorten the last substep
            n = math.ceil(dt_s / h)
            last = dt_s - (n - 1) * h
        gz = self.ground_z_ned_m
        weight_accel = pc.g + fd[2] * pc.inv_m  # NED z acceleration without thrust
        s, w = self._s, self._w
        u = plant_inputs(pc, rotor_force_torque(pc, w), fd)
        for i in range(n):
            hi = h if i < n - 1 else last
            alpha = self._alpha if hi == h else self._lag_factor(hi)
            if attitude:
                tx, ty, tz = pd_torque_kernel(cc, s, ref)
            else:
                tx, ty, tz = rate_torque_kernel(cc, s, ref)
            wc = mix_rotors(cc, thrust_cmd_n, tx, ty, tz)
            w = [
                w[0] + alpha * (wc[0] - w[0]),
                w[1] + alpha * (wc[1] - w[1]),
                w[2] + alpha * (wc[2] - w[2]),
                w[3] + alpha * (wc[3] - w[3]),
            ]
            u = plant_inputs(pc, rotor_force_torque(pc, w), fd)
            if self._on_ground:
                if weight_accel - u[0] >= 0.0:
                    continue  # thrust cannot lift it: stays put, level
                self._on_ground = False
            s = rk4_kernel(pc, s, u, hi)
            if gz is not None and s[2] >= gz:
                s = self._touchdown(s, gz)
                self._on_ground = True
        self._s, self._w = s, w
        self.t_s += dt_s
        self._state = None
        self._accel = self._specific_force(s, u)

    def _step_profile(
        self,
        loop: InnerLoop,
        attitude: bool,
        ref: Sequence[float],
        thrust_norm: float,
        dt_s: float,
        fd: tuple[float, float, float],
    ) -> None:
        """``step`` with a profile's inner loop: controller -> actuator lag on u -> RK4."""
        pc = self._pc
        h = self.params.physics_dt_s
        n = max(1, round(dt_s / h))
        last = h
        if abs(dt_s - n * h) > 1e-9 * h:
            n = math.ceil(dt_s / h)
            last = dt_s - (n - 1) * h
        gz = self.ground_z_ned_m
        weight_accel = pc.g + fd[2] * pc.inv_m
        w_max, kdw = self.params.rotor_speed_max_rad_s, self.angular_damping_n_m_s
        s, uu = self._s, self._u
        u = plant_inputs(pc, rotor_force_torque(pc, self._w), fd)
        for i in range(n):
            hi = h if i < n - 1 else last
            alpha = self._alpha if hi == h else self._lag_factor(hi)
            uc = loop.actuators(s, ref, attitude, thrust_norm, hi)
            uu = [uu[j] + alpha * (uc[j] - uu[j]) for j in range(4)]
            ft = rotor_force_torque(pc, [w_max * math.sqrt(v) for v in uu])
            ft = (ft[0], ft[1] - kdw * s[10], ft[2] - kdw * s[11], ft[3] - kdw * s[12])
            u = plant_inputs(pc, ft, fd)
            if self._on_ground:
                if weight_accel - u[0] >= 0.0:
                    continue
                self._on_ground = False
            s = rk4_kernel(pc, s, u, hi)
            if gz is not None and s[2] >= gz:
                s = self._touchdown(s, gz)
                self._on_ground = True
        self._s, self._u = s, uu
        self._w = [w_max * math.sqrt(v) for v in uu]
        self.t_s += dt_s
        self._state = None
        self._accel = self._specific_force(s, u)

    @staticmethod
    def _touchdown(s: list[float], gz: float) -> list[float]:
        qw, qx, qy, qz = s[6], s[7], s[8], s[9]
        yaw = math.atan2(2.0 * (qw * qz + qx * qy), 1.0 - 2.0 * (qy * qy + qz * qz))
        c, sn = math.cos(0.5 * yaw), math.sin(0.5 * yaw)
        return [s[0], s[1], gz, 0.0, 0.0, 0.0, c, 0.0, 0.0, sn, 0.0, 0.0, 0.0]

    def _specific_force(
        self, s: list[float], u: tuple[float, float, float, float, float, float, float]
    ) -> tuple[float, float, float]:
        if self._on_ground:
            return (0.0, 0.0, -self.params.g_m_s2)
        qw, qx, qy, qz = s[6], s[7], s[8], s[9]
        a_t, dm, g = u[0], self._pc.drag_over_m, self._pc.g
        return (
            -a_t * 2.0 * (qx * qz + qw * qy) + u[4] - dm * s[3],
            -a_t * 2.0 * (qy * qz - qw * qx) + u[5] - dm * s[4],
            -a_t * (1.0 - 2.0 * (qx * qx + qy * qy)) + (u[6] - g) - dm * s[5],
        )

    @staticmethod
    def step_group(
        group: list[Airframe],
        cmds: list[AttitudeThrustCmd],
        dt_s: float,
        fd_list: list[tuple[float, float, float]],
    ) -> None:
        """Airframe.step on arrays over ``group`` (one params, attitude commands, dt_s > 0)."""
        a0 = group[0]
        pc, cc, params = a0._pc, a0._cc, a0.params
        qd = list(np.array([c.q_ned_frd for c in cmds]).T)
        thrust_cmd_n = np.array([c.thrust_norm for c in cmds]) * cc.max_thrust_n
        fd = list(np.array(fd_list).T)
        gz_l = [a.ground_z_ned_m for a in group]
        gz = np.array([math.inf if g is None else g for g in gz_l])
        h = params.physics_dt_s
        n = max(1, round(dt_s / h))
        last = h
        if abs(dt_s - n * h) > 1e-9 * h:  # not a multiple of h: shorten the last substep
            n = math.ceil(dt_s / h)
            last = dt_s - (n - 1) * h
        weight_accel = pc.g + fd[2] * pc.inv_m
        s = list(np.array([a._s for a in group]).T)
        w = list(np.array([a._w for a in group]).T)
        on_ground = np.array([a._on_ground for a in group])
        u = plant_inputs(pc, rotor_force_torque(pc, w), fd)
        for i in range(n):
            hi = h if i < n - 1 else last
            alpha = a0._alpha if hi == h else a0._lag_factor(hi)
            tx, ty, tz = pd_torque_kernel_many(cc, s, qd)
            wc = mix_rotors_many(cc, thrust_cmd_n, tx, ty, tz)
            w = [w[j] + alpha * (wc[j] - w[j]) for j in range(4)]
            u = plant_inputs(pc, rotor_force_torque(pc, w), fd)
            stay = on_ground & (weight_accel - u[0] >= 0.0)  # resting: thrust cannot lift it
            s_new = rk4_kernel(pc, s, u, hi, np.sqrt)
            s = [np.where(stay, s[j], s_new[j]) for j in range(13)] if stay.any() else s_new
            down = ~stay & (s[2] >= gz)
            on_ground = stay | down
            for k in np.flatnonzero(down).tolist():  # touchdown: rare, per lane
                col = Airframe._touchdown([float(x[k]) for x in s], float(gz[k]))
                for j in range(13):
                    s[j][k] = col[j]
        s_rows = np.array(s).T.tolist()
        w_rows = np.array(w).T.tolist()
        u_rows = np.array(u).T.tolist()
        for k, a in enumerate(group):
            a._s, a._w = s_rows[k], w_rows[k]
            a._on_ground = bool(on_ground[k])
            a.t_s += dt_s
            a._state = None
            a._accel = a._specific_force(a._s, tuple(u_rows[k]))
