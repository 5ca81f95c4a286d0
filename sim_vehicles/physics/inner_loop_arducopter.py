"""ArduCopter's multicopter inner loop (sim_vehicles.physics.profiles ``arducopter``; structure,
sources and figures: docs/vehicle_profiles.md): AC_AttitudeControl input shaping
(input_shaping_angle: sqrt controller with 1/ATC_INPUT_TC, acceleration limited), angle P with the
shaped rate fed forward, AC_PID rate loop, get_throttle_boosted (ATC_ANGLE_BOOST) and
AP_MotorsMatrix::output_armed_stabilizing (roll/pitch first, throttle moved to make room).

Each ``actuators`` call is one controller cycle at the physics substep -> per-rotor thrust
fractions in [0, 1] (MOT_THST_EXPO linearises SITL's motors). Rotor order and geometry:
dynamics.ROTOR_LAYOUT (quad_x). Frames NED / FRD. Pure: imports only the standard library.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

from sim_vehicles.physics.dynamics import ROTOR_LAYOUT
from sim_vehicles.physics.loop_math import (
    Quat,
    Vec3,
    clamp,
    dcm_z,
    from_rotation_vector,
    lpf_alpha,
    qinv,
    qmul,
    qnormalize,
    rotate,
    rotation_vector,
)
from sim_vehicles.physics.profiles import ArduCopterGains

U4 = tuple[float, float, float, float]
_LAYOUT = ROTOR_LAYOUT["quad_x"]
_S2 = math.sqrt(0.5)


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
        return clamp(rate, -abs(error) / dt, abs(error) / dt)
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
    pitch = math.asin(clamp(2.0 * (w * y - z * x), -1.0, 1.0))
    inverted_factor = clamp(10.0 * math.cos(pitch) * math.cos(roll), 0.0, 1.0)
    cos_tilt = dcm_z(q)[2]
    return throttle * inverted_factor / clamp(cos_tilt, 0.1, 1.0)


def ardu_mix(torque: Vec3, throttle: float, hover: float, g: ArduCopterGains) -> U4:
    """AP_MotorsMatrix::output_armed_stabilizing (compensation gain 1): roll and pitch first;
    yaw limited to the room left (at least MOT_YAW_HEADROOM); throttle set where roll/pitch/yaw
    fit, then moved back towards the request as far as room allows. The throttle may rise above
    the request up to throttle_avg_max (ATC_THR_MIX_MAX of the way to hover)."""
    rr, pp, yy = torque
    thr = clamp(throttle, 0.0, 1.0)
    avg_max = max(thr, thr * (1.0 - g.thr_mix_max) + hover * g.thr_mix_max)
    avg_max = clamp(avg_max, thr, 1.0)
    best = min(0.5, avg_max)
    rp = [rr * ARDU_MIX_ROLL[i] + pp * ARDU_MIX_PITCH[i] for i in range(4)]
    yaw_allowed = 1.0
    for i in range(4):
        room = 1.0 - (best + rp[i]) if yy * ARDU_MIX_YAW[i] > 0.0 else best + rp[i]
        yaw_allowed = min(yaw_allowed, max(room, 0.0) / abs(ARDU_MIX_YAW[i]))
    yaw_allowed = max(yaw_allowed, g.yaw_headroom)
    yy = clamp(yy, -yaw_allowed, yaw_allowed)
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
        clamp(base + scale * out[0], 0.0, 1.0),
        clamp(base + scale * out[1], 0.0, 1.0),
        clamp(base + scale * out[2], 0.0, 1.0),
        clamp(base + scale * out[3], 0.0, 1.0),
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
            err = rotation_vector(qmul(qinv(self._target), (ref[0], ref[1], ref[2], ref[3])))
            for k in range(3):
                want = sqrt_controller(err[k], 1.0 / max(g.input_tc_s, 0.01), accel[k], h)
                dv = accel[k] * h
                vt = self._ang_vel_t[k]
                self._ang_vel_t[k] = clamp(want, vt - dv, vt + dv)
        else:  # input_rate_bf_roll_pitch_yaw: rates slewed at the acceleration limits
            for k in range(3):
                dv = accel[k] * h
                vt = self._ang_vel_t[k]
                self._ang_vel_t[k] = clamp(ref[k], vt - dv, vt + dv)
        wt = (self._ang_vel_t[0], self._ang_vel_t[1], self._ang_vel_t[2])
        self._target = qnormalize(
            qmul(self._target, from_rotation_vector((wt[0] * h, wt[1] * h, wt[2] * h)))
        )
        # attitude_controller_run_quat: error to the target in body axes, sqrt-P, plus the
        # target's rate rotated into the body frame
        q_e = qmul(qinv(q), self._target)
        e = rotation_vector(q_e)
        ff = rotate(q_e, wt)
        lims = (
            clamp(accel[0] / 2.0, ARDU_ACCEL_RP_MIN, ARDU_ACCEL_RP_MAX),
            clamp(accel[1] / 2.0, ARDU_ACCEL_RP_MIN, ARDU_ACCEL_RP_MAX),
            clamp(accel[2] / 2.0, ARDU_ACCEL_Y_MIN, ARDU_ACCEL_Y_MAX),
        )
        rate_t = [sqrt_controller(e[k], g.angle_p_1_s, lims[k], h) + ff[k] for k in range(3)]
        self.rate_sp = (rate_t[0], rate_t[1], rate_t[2])
        # AC_PID rate loop: target filter (FLTT) and D filter (FLTD) at rate_d_filter_hz
        a = lpf_alpha(g.rate_d_filter_hz, h)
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
            self._int[k] = clamp(
                self._int[k] + i_gain[k] * errs[k] * h, -g.rate_rp_imax, g.rate_rp_imax
            )
            out[k] = clamp(p[k] * errs[k] + self._int[k] + d[k] * self._d_f[k], -1.0, 1.0)
        self._err_prev = errs
        thr = ardu_throttle_boosted(thrust, q) if g.angle_boost else thrust
        return ardu_mix((out[0], out[1], out[2]), thr, self.hover_throttle, g)
