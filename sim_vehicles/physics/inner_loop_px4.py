"""PX4 release/1.18's multicopter inner loop (sim_vehicles.physics.profiles ``px4``; structure,
sources and figures: docs/vehicle_profiles.md): AttitudeControl's reference model (MC_REF_W_N,
stepped on each new setpoint) and update (reduced attitude, MC_YAW_WEIGHT, rate limits),
RateControl::update (P + I + D on the measured angular acceleration, K), and
ControlAllocationSequentialDesaturation::mixAirmodeDisabled with its normalised quad-X mix, on
EKF2's attitude estimate (px4_estimator.TiltBias: the true attitude with its tilt error).

Each ``actuators`` call is one controller cycle at the physics substep -> per-rotor outputs u_i in
[0, 1], each the fraction of that rotor's maximum thrust (SIH: thrust linear in u). Rotor order
and geometry: dynamics.ROTOR_LAYOUT (PX4 numbering, quad_x). Frames NED / FRD.
Pure: imports only the standard library.
"""

from __future__ import annotations

import collections
import math
from collections.abc import Sequence

from sim_vehicles.physics.dynamics import ROTOR_LAYOUT
from sim_vehicles.physics.loop_math import (
    Quat,
    Vec3,
    canonical,
    clamp,
    dcm_z,
    from_rotation_vector,
    lpf_alpha,
    qinv,
    qmul,
    qnormalize,
    rotate,
)
from sim_vehicles.physics.profiles import Px4Gains
from sim_vehicles.physics.px4_estimator import PositionError, TiltBias

U4 = tuple[float, float, float, float]
_LAYOUT = ROTOR_LAYOUT["quad_x"]


def px4_reference_step(
    g: Px4Gains, q_ref: Quat, omega_c: Vec3, qd: Quat, dt_s: float
) -> tuple[Quat, Vec3]:
    """AttitudeControl::propagateReferenceModel on a new setpoint ``qd``, ``dt_s`` after the
    previous one: a critically damped 2nd-order model (MC_REF_W_N), exact ZOH over dt, in the
    tangent space of q_ref (no yaw-rate command: SET_ATTITUDE_TARGET's rates are ignored).
    Returns the new (q_ref, omega_correction [rad/s, q_ref body])."""
    wn = g.ref_w_n_rad_s
    qe = canonical(qmul(qinv(q_ref), qd))
    e = (2.0 * qe[1], 2.0 * qe[2], 2.0 * qe[3])
    w_dt = wn * dt_s
    emt = math.exp(-w_dt)
    a, b = (1.0 + w_dt) * emt, dt_s * emt
    gamma, delta = wn * wn * dt_s * emt, (1.0 - w_dt) * emt
    dphi = (
        (1.0 - a) * e[0] + b * omega_c[0],
        (1.0 - a) * e[1] + b * omega_c[1],
        (1.0 - a) * e[2] + b * omega_c[2],
    )
    omega = (
        gamma * e[0] + delta * omega_c[0],
        gamma * e[1] + delta * omega_c[1],
        gamma * e[2] + delta * omega_c[2],
    )
    return qnormalize(qmul(q_ref, from_rotation_vector(dphi))), omega


def px4_attitude_rate_setpoint(
    g: Px4Gains, q: Quat, qd: Quat, omega_c: Vec3 = (0.0, 0.0, 0.0)
) -> Vec3:
    """PX4 AttitudeControl::update: body-rate setpoint [rad/s, FRD] towards ``qd`` (the
    reference model's attitude), plus its rate ``omega_c`` fed forward by MC_REF_FF.

    Tilt first: the reduced attitude turns the body z axis onto the desired one by the
    shortest rotation; yaw is then mixed in with weight MC_YAW_WEIGHT (and MC_YAW_P divided by
    it, as setProportionalGain does). Error 2 vec(canonical(q^-1 qd)) times the P gains,
    clamped to MC_*RATE_MAX.
    """
    ez, ezd = dcm_z(q), dcm_z(qd)
    cr = (
        ez[1] * ezd[2] - ez[2] * ezd[1],
        ez[2] * ezd[0] - ez[0] * ezd[2],
        ez[0] * ezd[1] - ez[1] * ezd[0],
    )
    dot = ez[0] * ezd[0] + ez[1] * ezd[1] + ez[2] * ezd[2]
    if math.sqrt(cr[0] ** 2 + cr[1] ** 2 + cr[2] ** 2) < 1e-6 and dot < 0.0:
        qd_red = qd  # 180 deg apart: no unique shortest tilt, use the full attitude
    else:
        qd_red = qnormalize((dot + 1.0, cr[0], cr[1], cr[2]))
        if abs(qd_red[1]) > 1.0 - 1e-5 or abs(qd_red[2]) > 1.0 - 1e-5:
            qd_red = qd
        else:
            qd_red = qmul(qd_red, q)
    q_mix = canonical(qmul(qinv(qd_red), qd))
    w = g.yaw_weight
    c0, c3 = clamp(q_mix[0], -1.0, 1.0), clamp(q_mix[3], -1.0, 1.0)
    qd_w = qmul(qd_red, (math.cos(w * math.acos(c0)), 0.0, 0.0, math.sin(w * math.asin(c3))))
    qe = canonical(qmul(qinv(q), qd_w))
    gains = (g.roll_p_1_s, g.pitch_p_1_s, g.yaw_p_1_s / w)
    limits = (g.roll_rate_max_rad_s, g.pitch_rate_max_rad_s, g.yaw_rate_max_rad_s)
    ff: Vec3 = (0.0, 0.0, 0.0)
    if g.ref_ff > 0.0:  # rotate the model's rate from q_ref's body into the current body
        f = rotate(qmul(qinv(q), qd), omega_c)
        cap = g.ref_ff_max_rad_s if g.ref_ff_max_rad_s > 0.0 else math.inf
        ff = tuple(clamp(g.ref_ff * v, -cap, cap) for v in f)  # type: ignore[assignment]
    return (
        clamp(2.0 * qe[1] * gains[0] + ff[0], -limits[0], limits[0]),
        clamp(2.0 * qe[2] * gains[1] + ff[1], -limits[1], limits[1]),
        clamp(2.0 * qe[3] * gains[2] + ff[2], -limits[2], limits[2]),
    )


def _px4_desat_gain(sp: list[float], vec: Sequence[float], hi: float) -> float:
    """ControlAllocationSequentialDesaturation::computeDesaturationGain, outputs in [0, hi]."""
    if min(sp) >= 0.0 and max(sp) <= hi:  # the usual case: nothing saturated, gain 0
        return 0.0
    k_min = k_max = 0.0
    for s, v in zip(sp, vec, strict=True):
        if abs(v) < 0.2:
            continue
        if s < 0.0:
            k = -s / v
            k_min, k_max = min(k_min, k), max(k_max, k)
        if s > hi:
            k = (hi - s) / v
            k_min, k_max = min(k_min, k), max(k_max, k)
    return k_min + k_max


def _px4_desaturate(
    sp: list[float], vec: Sequence[float], increase_only: bool = False, hi: float = 1.0
) -> None:
    gain = _px4_desat_gain(sp, vec, hi)
    if (increase_only and gain < 0.0) or gain == 0.0:  # 0: the second pass would find 0 too
        return
    for i in range(4):
        sp[i] += gain * vec[i]
    gain = 0.5 * _px4_desat_gain(sp, vec, hi)
    for i in range(4):
        sp[i] += gain * vec[i]


PX4_MIX_ROLL = tuple(-y for _, y, _ in _LAYOUT)
"""Normalised quad-X roll column: pseudo-inverse of the effectiveness, scaled so that the roll
column's norm^2 / (n/2) is 1 (updateControlAllocationMatrixScale): +-1/sqrt 2 per rotor."""
PX4_MIX_PITCH = tuple(x for x, _, _ in _LAYOUT)
PX4_MIX_YAW = tuple(spin for _, _, spin in _LAYOUT)
"""Yaw column scaled to a maximum of 1."""
PX4_MIX_THRUST_Z = (-1.0, -1.0, -1.0, -1.0)
PX4_YAW_MARGIN = 0.15
"""MINIMUM_YAW_MARGIN: yaw may use 15 % beyond full output before being desaturated."""


def px4_allocate(torque_n: Vec3, thrust_norm: float) -> U4:
    """mixAirmodeDisabled (MC_AIRMODE = 0): normalised torque (roll, pitch, yaw) and collective
    thrust in [0, 1] -> actuator outputs in [0, 1].

    Roll and pitch are mixed with thrust; thrust may only be reduced to make room for them, then
    roll and pitch are scaled down; yaw is added last and desaturated on its own (with a 15 %
    margin), then thrust is reduced again if needed.
    """
    tr, tp, ty = torque_n
    sp = [thrust_norm + PX4_MIX_ROLL[i] * tr + PX4_MIX_PITCH[i] * tp for i in range(4)]
    _px4_desaturate(sp, PX4_MIX_THRUST_Z, increase_only=True)
    _px4_desaturate(sp, PX4_MIX_ROLL)
    _px4_desaturate(sp, PX4_MIX_PITCH)
    for i in range(4):
        sp[i] += PX4_MIX_YAW[i] * ty
    _px4_desaturate(sp, PX4_MIX_YAW, hi=1.0 + PX4_YAW_MARGIN)
    _px4_desaturate(sp, PX4_MIX_THRUST_Z, increase_only=True)
    return (
        clamp(sp[0], 0.0, 1.0),
        clamp(sp[1], 0.0, 1.0),
        clamp(sp[2], 0.0, 1.0),
        clamp(sp[3], 0.0, 1.0),
    )


STREAM_PERIOD_S = 0.02
"""Period of the setpoint stream assumed before a reset (the agent's 50 Hz)."""


class Px4InnerLoop:
    """PX4 attitude -> rate -> allocation (see module docstring); state: rate integrators and
    the gyro / angular-acceleration filters."""

    def __init__(self, gains: Px4Gains, seed: int = 0) -> None:
        """``seed``: of the estimator's tilt and position errors (px4_estimator.TiltBias,
        PositionError), one per vehicle."""
        self.gains = gains
        self.tilt_bias = TiltBias(seed)
        self.position_error = PositionError(seed)
        self.reset()

    def reset(self, q_ned_frd: Quat | None = None, thrust_norm: float | None = None) -> None:
        """Forget the loop's state. ``q_ned_frd``: the vehicle's attitude, taken as the
        reference model's state as if it had been hovering under a setpoint stream of it with
        the agent's period (so the next setpoint propagates the model, as in a running stream);
        None: the first setpoint snaps the model, as PX4's first ever. ``thrust_norm``: the
        thrust commanded until now (fills the thrust delay); None: the first command's."""
        self._int = [0.0, 0.0, 0.0]
        self._rate_f: list[float] | None = None
        self._accel_f = [0.0, 0.0, 0.0]
        self._rate_prev = [0.0, 0.0, 0.0]
        self.rate_sp: Vec3 = (0.0, 0.0, 0.0)
        self.q_ref: Quat | None = q_ned_frd
        self._omega_c: Vec3 = (0.0, 0.0, 0.0)
        self._since_sp_s = STREAM_PERIOD_S if q_ned_frd is not None else 0.0
        self._clock_s = 0.0
        self._thrust_fifo: collections.deque[tuple[float, float]] = collections.deque()
        if thrust_norm is not None:
            self._thrust_fifo.append((-math.inf, thrust_norm))

    def estimate(self, q_ned_frd: Quat) -> Quat:
        """EKF2's attitude for the true ``q_ned_frd`` (px4_estimator.TiltBias)."""
        g = self.gains
        return self.tilt_bias.estimate(
            q_ned_frd, g.ekf_tilt_bias_n_m_s2, g.ekf_tilt_bias_e_m_s2, g.ekf_tilt_offset_sd_m_s2
        )

    def setpoint(self, ref: Sequence[float], attitude: bool) -> None:
        """A new setpoint arrived (mc_att_control: vehicle_attitude_setpoint updated): the
        reference model moves over the time since the previous one (the first one snaps)."""
        if not attitude:
            return
        qd = (ref[0], ref[1], ref[2], ref[3])
        if self.q_ref is None or self._since_sp_s <= 0.0:
            self.q_ref, self._omega_c = qd, (0.0, 0.0, 0.0)
        else:
            self.q_ref, self._omega_c = px4_reference_step(
                self.gains, self.q_ref, self._omega_c, qd, self._since_sp_s
            )
        self._since_sp_s = 0.0

    def actuators(
        self, s: Sequence[float], ref: Sequence[float], attitude: bool, thrust: float, h: float
    ) -> U4:
        """One cycle: state ``s`` (13-state), ``ref`` = q_ned_frd (attitude) or body rates."""
        g = self.gains
        self.tilt_bias.step(h, g.ekf_tilt_wander_m_s2, g.ekf_tilt_wander_time_s)
        self.position_error.step(
            h, g.ekf_pos_vel_sd_m_s, g.ekf_pos_vel_time_s, g.ekf_pos_time_s, g.ekf_pos_noise_m
        )
        q = self.estimate((s[6], s[7], s[8], s[9]))  # PX4 holds its estimate
        rate = (s[10], s[11], s[12])
        self._since_sp_s += h
        if attitude:
            if self.q_ref is None:
                self.setpoint(ref, attitude)
            assert self.q_ref is not None
            self.rate_sp = px4_attitude_rate_setpoint(g, q, self.q_ref, self._omega_c)
        else:
            self.rate_sp = (ref[0], ref[1], ref[2])
        if self._rate_f is None:
            self._rate_f, self._rate_prev = list(rate), list(rate)
        a_g, a_d = lpf_alpha(g.gyro_cutoff_hz, h), lpf_alpha(g.dgyro_cutoff_hz, h)
        p = (g.roll_rate_p, g.pitch_rate_p, g.yaw_rate_p)
        i_gain = (g.roll_rate_i, g.pitch_rate_i, g.yaw_rate_i)
        d = (g.roll_rate_d, g.pitch_rate_d, 0.0)
        torque = [0.0, 0.0, 0.0]
        for k in range(3):
            self._rate_f[k] += a_g * (rate[k] - self._rate_f[k])
            self._accel_f[k] += a_d * ((rate[k] - self._rate_prev[k]) / h - self._accel_f[k])
            self._rate_prev[k] = rate[k]
            err = self.rate_sp[k] - self._rate_f[k]
            torque[k] = g.rate_k * (p[k] * err + self._int[k] - d[k] * self._accel_f[k])
            # RateControl::updateIntegral: I gain reduced with the rate error (400 deg/s -> 0)
            i_factor = err / math.radians(400.0)
            i_factor = max(0.0, 1.0 - i_factor * i_factor)
            lim = g.rate_int_lim
            self._int[k] = clamp(
                self._int[k] + i_factor * g.rate_k * i_gain[k] * err * h, -lim, lim
            )
        return px4_allocate((torque[0], torque[1], torque[2]), self._delayed_thrust(thrust, h))

    def _delayed_thrust(self, thrust: float, h: float) -> float:
        """The thrust command of ``thrust_delay_s`` ago (the oldest known before that)."""
        self._clock_s += h
        fifo = self._thrust_fifo
        fifo.append((self._clock_s, thrust))
        due = self._clock_s - self.gains.thrust_delay_s
        while len(fifo) > 1 and fifo[1][0] <= due + 1e-12:
            fifo.popleft()
        return fifo[0][1]
