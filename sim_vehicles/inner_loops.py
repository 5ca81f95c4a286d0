"""Stateful inner loops of the realistic vehicle profiles (sim_vehicles.profiles).

Each ``actuators`` call is one controller cycle at the physics substep: attitude (or body-rate)
setpoint + collective thrust -> per-rotor actuator outputs u_i in [0, 1], each the fraction of
that rotor's maximum thrust (thrust linear in u, as SIH and ArduCopter's linearised motors).
Rotor order and geometry: dynamics.ROTOR_LAYOUT (PX4 numbering, quad_x).

- ``Px4InnerLoop``: PX4 AttitudeControl's reference model (MC_REF_W_N, stepped on each new
  setpoint) and update (reduced attitude, MC_YAW_WEIGHT, rate limits),
  RateControl::update (P + I + D on the measured angular acceleration, K), and
  ControlAllocationSequentialDesaturation::mixAirmodeDisabled with its normalised quad-X mix.
- ``ArduCopterInnerLoop``: AC_AttitudeControl input shaping (input_shaping_angle: sqrt
  controller with 1/ATC_INPUT_TC, acceleration limited), angle P with the shaped rate fed
  forward, AC_PID rate loop, get_throttle_boosted (ATC_ANGLE_BOOST) and
  AP_MotorsMatrix::output_armed_stabilizing (roll/pitch first, throttle moved to make room).

Frames: NED / FRD, quaternions (w, x, y, z). Pure: imports only the standard library.
"""

from __future__ import annotations

import collections
import math
from collections.abc import Sequence

from sim_vehicles.dynamics import ROTOR_LAYOUT
from sim_vehicles.profiles import ArduCopterGains, Px4Gains

Quat = tuple[float, float, float, float]
Vec3 = tuple[float, float, float]
U4 = tuple[float, float, float, float]

_LAYOUT = ROTOR_LAYOUT["quad_x"]
_S2 = math.sqrt(0.5)


def _qmul(a: Sequence[float], b: Sequence[float]) -> Quat:
    aw, ax, ay, az = a[0], a[1], a[2], a[3]
    bw, bx, by, bz = b[0], b[1], b[2], b[3]
    return (
        aw * bw - ax * bx - ay * by - az * bz,
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
    )


def _qinv(q: Sequence[float]) -> Quat:
    return (q[0], -q[1], -q[2], -q[3])


def _qnormalize(q: Sequence[float]) -> Quat:
    n = math.sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3])
    return (q[0] / n, q[1] / n, q[2] / n, q[3] / n)


def _canonical(q: Quat) -> Quat:
    return (-q[0], -q[1], -q[2], -q[3]) if q[0] < 0.0 else q


def _dcm_z(q: Sequence[float]) -> Vec3:
    """Body z axis in NED (third column of R(q))."""
    w, x, y, z = q[0], q[1], q[2], q[3]
    return (2.0 * (x * z + w * y), 2.0 * (y * z - w * x), 1.0 - 2.0 * (x * x + y * y))


def _rotate(q: Sequence[float], v: Vec3) -> Vec3:
    """R(q) v."""
    p = _qmul(_qmul(q, (0.0, v[0], v[1], v[2])), _qinv(q))
    return (p[1], p[2], p[3])


def _rotation_vector(q: Quat) -> Vec3:
    """Axis * angle [rad] of the canonical unit quaternion ``q``."""
    w, x, y, z = _canonical(q)
    s = math.sqrt(x * x + y * y + z * z)
    if s < 1e-12:
        return (2.0 * x, 2.0 * y, 2.0 * z)
    k = 2.0 * math.atan2(s, w) / s
    return (k * x, k * y, k * z)


def _from_rotation_vector(v: Vec3) -> Quat:
    a = math.sqrt(v[0] * v[0] + v[1] * v[1] + v[2] * v[2])
    if a < 1e-12:
        return _qnormalize((1.0, 0.5 * v[0], 0.5 * v[1], 0.5 * v[2]))
    s = math.sin(0.5 * a) / a
    return (math.cos(0.5 * a), s * v[0], s * v[1], s * v[2])


def _lpf_alpha(cutoff_hz: float, h: float) -> float:
    return -math.expm1(-2.0 * math.pi * cutoff_hz * h)


def _clamp(v: float, lo: float, hi: float) -> float:
    return lo if v < lo else (hi if v > hi else v)


# ------------------------------------------------------------------------------------ PX4


def px4_reference_step(
    g: Px4Gains, q_ref: Quat, omega_c: Vec3, qd: Quat, dt_s: float
) -> tuple[Quat, Vec3]:
    """AttitudeControl::propagateReferenceModel on a new setpoint ``qd``, ``dt_s`` after the
    previous one: a critically damped 2nd-order model (MC_REF_W_N), exact ZOH over dt, in the
    tangent space of q_ref (no yaw-rate command: SET_ATTITUDE_TARGET's rates are ignored).
    Returns the new (q_ref, omega_correction [rad/s, q_ref body])."""
    wn = g.ref_w_n_rad_s
    qe = _canonical(_qmul(_qinv(q_ref), qd))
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
    return _qnormalize(_qmul(q_ref, _from_rotation_vector(dphi))), omega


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
    ez, ezd = _dcm_z(q), _dcm_z(qd)
    cr = (
        ez[1] * ezd[2] - ez[2] * ezd[1],
        ez[2] * ezd[0] - ez[0] * ezd[2],
        ez[0] * ezd[1] - ez[1] * ezd[0],
    )
    dot = ez[0] * ezd[0] + ez[1] * ezd[1] + ez[2] * ezd[2]
    if math.sqrt(cr[0] ** 2 + cr[1] ** 2 + cr[2] ** 2) < 1e-6 and dot < 0.0:
        qd_red = qd  # 180 deg apart: no unique shortest tilt, use the full attitude
    else:
        qd_red = _qnormalize((dot + 1.0, cr[0], cr[1], cr[2]))
        if abs(qd_red[1]) > 1.0 - 1e-5 or abs(qd_red[2]) > 1.0 - 1e-5:
            qd_red = qd
        else:
            qd_red = _qmul(qd_red, q)
    q_mix = _canonical(_qmul(_qinv(qd_red), qd))
    w = g.yaw_weight
    c0, c3 = _clamp(q_mix[0], -1.0, 1.0), _clamp(q_mix[3], -1.0, 1.0)
    qd_w = _qmul(qd_red, (math.cos(w * math.acos(c0)), 0.0, 0.0, math.sin(w * math.asin(c3))))
    qe = _canonical(_qmul(_qinv(q), qd_w))
    gains = (g.roll_p_1_s, g.pitch_p_1_s, g.yaw_p_1_s / w)
    limits = (g.roll_rate_max_rad_s, g.pitch_rate_max_rad_s, g.yaw_rate_max_rad_s)
    ff: Vec3 = (0.0, 0.0, 0.0)
    if g.ref_ff > 0.0:  # rotate the model's rate from q_ref's body into the current body
        f = _rotate(_qmul(_qinv(q), qd), omega_c)
        cap = g.ref_ff_max_rad_s if g.ref_ff_max_rad_s > 0.0 else math.inf
        ff = tuple(_clamp(g.ref_ff * v, -cap, cap) for v in f)  # type: ignore[assignment]
    return (
        _clamp(2.0 * qe[1] * gains[0] + ff[0], -limits[0], limits[0]),
        _clamp(2.0 * qe[2] * gains[1] + ff[1], -limits[1], limits[1]),
        _clamp(2.0 * qe[3] * gains[2] + ff[2], -limits[2], limits[2]),
    )


def _px4_desat_gain(sp: list[float], vec: Sequence[float], hi: float) -> float:
    """ControlAllocationSequentialDesaturation::computeDesaturationGain, outputs in [0, hi]."""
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
    if increase_only and gain < 0.0:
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
        _clamp(sp[0], 0.0, 1.0),
        _clamp(sp[1], 0.0, 1.0),
        _clamp(sp[2], 0.0, 1.0),
        _clamp(sp[3], 0.0, 1.0),
    )


STREAM_PERIOD_S = 0.02
"""Period of the setpoint stream assumed before a reset (the agent's 50 Hz)."""


class Px4InnerLoop:
    """PX4 attitude -> rate -> allocation (see module docstring); state: rate integrators and
    the gyro / angular-acceleration filters."""

    def __init__(self, gains: Px4Gains) -> None:
        self.gains = gains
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
        q = (s[6], s[7], s[8], s[9])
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
        a_g, a_d = _lpf_alpha(g.gyro_cutoff_hz, h), _lpf_alpha(g.dgyro_cutoff_hz, h)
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
            self._int[k] = _clamp(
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


# ------------------------------------------------------------------------------ ArduCopter


def sqrt_controller(error: float, p: float, second_ord_lim: float, dt: float) -> float:
    """AP_Math sqrt_controller: linear P near zero, sqrt (constant deceleration) beyond
    second_ord_lim / p^2, never overshooting in one step."""
    if second_ord_lim <= 0.0:
        rate = error * p
    else:
        linear = second_ord_lim / (p * p)
        if error > linear:
            rate = math.sqrt(2.0 * second_ord_lim * (error - linear / 2.0))
        elif error < -linear:
            rate = -math.sqrt(2.0 * second_ord_lim * (-error - linear / 2.0))
        else:
            rate = error * p
    if dt > 0.0:
        return _clamp(rate, -abs(error) / dt, abs(error) / dt)
    return rate


ARDU_MIX_ROLL = tuple(-y * 0.5 / _S2 for _, y, _ in _LAYOUT)
"""AP_MotorsMatrix quad X factors, normalised to a largest roll/pitch/yaw factor of 0.5."""
ARDU_MIX_PITCH = tuple(x * 0.5 / _S2 for x, _, _ in _LAYOUT)
ARDU_MIX_YAW = tuple(0.5 * spin for _, _, spin in _LAYOUT)
ARDU_ACCEL_RP_MIN = math.radians(40.0)
ARDU_ACCEL_RP_MAX = math.radians(720.0)
ARDU_ACCEL_Y_MIN = math.radians(10.0)
ARDU_ACCEL_Y_MAX = math.radians(120.0)


def ardu_throttle_boosted(throttle: float, q: Quat) -> float:
    """AC_AttitudeControl_Multi::get_throttle_boosted: throttle / cos(tilt), faded out between
    60 and 90 deg of tilt, the boost capped at 1 / 0.1."""
    w, x, y, z = q
    roll = math.atan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y))
    pitch = math.asin(_clamp(2.0 * (w * y - z * x), -1.0, 1.0))
    inverted_factor = _clamp(10.0 * math.cos(pitch) * math.cos(roll), 0.0, 1.0)
    cos_tilt = _dcm_z(q)[2]
    return throttle * inverted_factor / _clamp(cos_tilt, 0.1, 1.0)


def ardu_mix(torque: Vec3, throttle: float, hover: float, g: ArduCopterGains) -> U4:
    """AP_MotorsMatrix::output_armed_stabilizing (compensation gain 1): roll and pitch first;
    yaw limited to the room left (at least MOT_YAW_HEADROOM); throttle set where roll/pitch/yaw
    fit, then moved back towards the request as far as room allows. The throttle may rise above
    the request up to throttle_avg_max (ATC_THR_MIX_MAX of the way to hover)."""
    rr, pp, yy = torque
    thr = _clamp(throttle, 0.0, 1.0)
    avg_max = max(thr, thr * (1.0 - g.thr_mix_max) + hover * g.thr_mix_max)
    avg_max = _clamp(avg_max, thr, 1.0)
    best = min(0.5, avg_max)
    rp = [rr * ARDU_MIX_ROLL[i] + pp * ARDU_MIX_PITCH[i] for i in range(4)]
    yaw_allowed = 1.0
    for i in range(4):
        room = 1.0 - (best + rp[i]) if yy * ARDU_MIX_YAW[i] > 0.0 else best + rp[i]
        yaw_allowed = min(yaw_allowed, max(room, 0.0) / abs(ARDU_MIX_YAW[i]))
    yaw_allowed = max(yaw_allowed, g.yaw_headroom)
    yy = _clamp(yy, -yaw_allowed, yaw_allowed)
    out = [rp[i] + yy * ARDU_MIX_YAW[i] for i in range(4)]
    low, high = min(out), max(out)
    scale = 1.0 / (high - low) if high - low > 1.0 else 1.0
    if avg_max + low < 0.0:
        scale = min(scale, -avg_max / low)
    low, high = low * scale, high * scale
    best = -low
    adj = thr - best
    if scale < 1.0 or adj < 0.0:
        adj = 0.0
    elif adj > 1.0 - (best + high):
        adj = 1.0 - (best + high)
    base = best + adj
    return (
        _clamp(base + scale * out[0], 0.0, 1.0),
        _clamp(base + scale * out[1], 0.0, 1.0),
        _clamp(base + scale * out[2], 0.0, 1.0),
        _clamp(base + scale * out[3], 0.0, 1.0),
    )


class ArduCopterInnerLoop:
    """ArduCopter input shaping -> angle P (+ shaped rate) -> rate PID -> boost -> mixer; state:
    the shaped attitude target and its rate, the rate PIDs' integrators and filters."""

    def __init__(self, gains: ArduCopterGains, hover_throttle: float) -> None:
        self.gains = gains
        self.hover_throttle = hover_throttle
        self._target: Quat | None = None
        self.reset()

    def reset(self, q_ned_frd: Quat | None = None, thrust_norm: float | None = None) -> None:
        """Forget the loop's state; the shaped target restarts from the attitude."""
        self._target = q_ned_frd
        self._ang_vel_t = [0.0, 0.0, 0.0]
        self._int = [0.0, 0.0, 0.0]
        self._err_prev: list[float] | None = None
        self._d_f = [0.0, 0.0, 0.0]
        self._rate_t_f: list[float] | None = None
        self.rate_sp: Vec3 = (0.0, 0.0, 0.0)

    def setpoint(self, ref: Sequence[float], attitude: bool) -> None:
        """A new setpoint arrived: nothing to do, the shaping runs every cycle."""

    def actuators(
        self, s: Sequence[float], ref: Sequence[float], attitude: bool, thrust: float, h: float
    ) -> U4:
        g = self.gains
        q = (s[6], s[7], s[8], s[9])
        rate = (s[10], s[11], s[12])
        if self._target is None:
            self._target = q
        accel = (g.accel_rp_max_rad_s2, g.accel_rp_max_rad_s2, g.accel_y_max_rad_s2)
        if attitude:  # input_quaternion: shape the target towards the request
            err = _rotation_vector(_qmul(_qinv(self._target), (ref[0], ref[1], ref[2], ref[3])))
            for k in range(3):
                want = sqrt_controller(err[k], 1.0 / max(g.input_tc_s, 0.01), accel[k], h)
                dv = accel[k] * h
                vt = self._ang_vel_t[k]
                self._ang_vel_t[k] = _clamp(want, vt - dv, vt + dv)
        else:  # input_rate_bf_roll_pitch_yaw: rates slewed at the acceleration limits
            for k in range(3):
                dv = accel[k] * h
                vt = self._ang_vel_t[k]
                self._ang_vel_t[k] = _clamp(ref[k], vt - dv, vt + dv)
        wt = (self._ang_vel_t[0], self._ang_vel_t[1], self._ang_vel_t[2])
        self._target = _qnormalize(
            _qmul(self._target, _from_rotation_vector((wt[0] * h, wt[1] * h, wt[2] * h)))
        )
        # attitude_controller_run_quat: error to the target in body axes, sqrt-P, plus the
        # target's rate rotated into the body frame
        q_e = _qmul(_qinv(q), self._target)
        e = _rotation_vector(q_e)
        ff = _rotate(q_e, wt)
        lims = (
            _clamp(accel[0] / 2.0, ARDU_ACCEL_RP_MIN, ARDU_ACCEL_RP_MAX),
            _clamp(accel[1] / 2.0, ARDU_ACCEL_RP_MIN, ARDU_ACCEL_RP_MAX),
            _clamp(accel[2] / 2.0, ARDU_ACCEL_Y_MIN, ARDU_ACCEL_Y_MAX),
        )
        rate_t = [sqrt_controller(e[k], g.angle_p_1_s, lims[k], h) + ff[k] for k in range(3)]
        self.rate_sp = (rate_t[0], rate_t[1], rate_t[2])
        # AC_PID rate loop: target filter (FLTT) and D filter (FLTD) at rate_d_filter_hz
        a = _lpf_alpha(g.rate_d_filter_hz, h)
        if self._rate_t_f is None:
            self._rate_t_f = list(rate_t)
        p = (g.rate_rp_p, g.rate_rp_p, g.rate_y_p)
        i_gain = (g.rate_rp_i, g.rate_rp_i, g.rate_y_i)
        d = (g.rate_rp_d, g.rate_rp_d, 0.0)
        out = [0.0, 0.0, 0.0]
        errs = [0.0, 0.0, 0.0]
        for k in range(3):
            self._rate_t_f[k] += a * (rate_t[k] - self._rate_t_f[k])
            errs[k] = self._rate_t_f[k] - rate[k]
        if self._err_prev is None:
            self._err_prev = list(errs)
        for k in range(3):
            self._d_f[k] += a * ((errs[k] - self._err_prev[k]) / h - self._d_f[k])
            self._int[k] = _clamp(
                self._int[k] + i_gain[k] * errs[k] * h, -g.rate_rp_imax, g.rate_rp_imax
            )
            out[k] = _clamp(p[k] * errs[k] + self._int[k] + d[k] * self._d_f[k], -1.0, 1.0)
        self._err_prev = errs
        thr = ardu_throttle_boosted(thrust, q) if g.angle_boost else thrust
        return ardu_mix((out[0], out[1], out[2]), thr, self.hover_throttle, g)


InnerLoop = Px4InnerLoop | ArduCopterInnerLoop


def make_inner_loop(gains: Px4Gains | ArduCopterGains, hover_throttle: float) -> InnerLoop:
    """A fresh inner loop for ``gains``; ``hover_throttle`` is MOT_THST_HOVER (ArduCopter)."""
    if isinstance(gains, Px4Gains):
        return Px4InnerLoop(gains)
    return ArduCopterInnerLoop(gains, hover_throttle)
