"""Vehicle profiles: which airframe and which inner loop a simulated vehicle flies.

- ``ideal``: today's vehicle (paper Table I airframe, 60 rad/s PD attitude loop, 10 ms motors).
- ``px4``: PX4 release/1.18 multicopter attitude and rate controllers with their default
  parameters, the control allocator's sequential desaturation (airmode off), flying the SIH
  quadrotor airframe (``10040_sihsim_quadx``, ``sih_params.yaml``).
- ``arducopter``: ArduCopter's AC_AttitudeControl (ATC_INPUT_TC input shaping, angle P, rate PID,
  ATC_ANGLE_BOOST) and AP_MotorsMatrix's roll/pitch-first mixer, flying ArduPilot's SITL ``quad``
  frame (``libraries/SITL/SIM_Frame``), with the SITL defaults of ``copter.parm``.

Each profile carries the values a real autopilot of that kind advertises over PARAM_REQUEST
(``advertised``). Structure, sources and measured step responses: docs/vehicle_profiles.md.
Pure: imports only the standard library and sim_vehicles.physics.params.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields
from typing import Literal

from sim_vehicles.physics.params import VehicleParams

ProfileName = Literal["ideal", "px4", "arducopter"]
PROFILE_NAMES: tuple[ProfileName, ...] = ("ideal", "px4", "arducopter")
DEFAULT_PROFILE: ProfileName = "ideal"

_ROTOR_SPEED_MAX_RAD_S = 450.0  # only scales kf, kd: thrust and torque are linear in u here


def _check_fields(obj: object, positive: tuple[str, ...], non_negative: tuple[str, ...]) -> None:
    for f in fields(obj):  # type: ignore[arg-type]
        v = getattr(obj, f.name)
        if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
            raise ValueError(f"{f.name}: must be a finite number, got {v!r}")
    for name in positive:
        if getattr(obj, name) <= 0.0:
            raise ValueError(f"{name}: must be > 0, got {getattr(obj, name)!r}")
    for name in non_negative:
        if getattr(obj, name) < 0.0:
            raise ValueError(f"{name}: must be >= 0, got {getattr(obj, name)!r}")


@dataclass(frozen=True)
class Px4Gains:
    """PX4 mc_att_control / mc_rate_control defaults (release/1.18 parameter files)."""

    ref_w_n_rad_s: float = 50.0
    """MC_REF_W_N: natural frequency of the critically damped reference model that smooths each
    new attitude setpoint [rad/s]."""
    ref_ff: float = 0.0
    """MC_REF_FF: gain of the reference model's rate feed-forward [-], in [0, 1] (default off)."""
    ref_ff_max_rad_s: float = math.radians(100.0)
    """MC_REF_FF_MAX: per-axis cap on that feed-forward (100 deg/s)."""
    roll_p_1_s: float = 4.0
    """MC_ROLL_P: roll rate setpoint per rad of attitude error [1/s]."""
    pitch_p_1_s: float = 4.0
    """MC_PITCH_P [1/s]."""
    yaw_p_1_s: float = 2.8
    """MC_YAW_P [1/s]."""
    yaw_weight: float = 0.4
    """MC_YAW_WEIGHT [-], in (0, 1]: yaw de-prioritised against roll/pitch."""
    roll_rate_max_rad_s: float = math.radians(220.0)
    """MC_ROLLRATE_MAX (220 deg/s)."""
    pitch_rate_max_rad_s: float = math.radians(220.0)
    """MC_PITCHRATE_MAX (220 deg/s)."""
    yaw_rate_max_rad_s: float = math.radians(200.0)
    """MC_YAWRATE_MAX (200 deg/s)."""
    roll_rate_p: float = 0.15
    """MC_ROLLRATE_P: normalised torque per rad/s of rate error."""
    roll_rate_i: float = 0.2
    """MC_ROLLRATE_I [1/s per rad/s]."""
    roll_rate_d: float = 0.003
    """MC_ROLLRATE_D [s per rad/s], on the measured angular acceleration."""
    pitch_rate_p: float = 0.15
    """MC_PITCHRATE_P."""
    pitch_rate_i: float = 0.2
    """MC_PITCHRATE_I."""
    pitch_rate_d: float = 0.003
    """MC_PITCHRATE_D."""
    yaw_rate_p: float = 0.2
    """MC_YAWRATE_P."""
    yaw_rate_i: float = 0.1
    """MC_YAWRATE_I."""
    rate_k: float = 1.0
    """MC_ROLLRATE_K = MC_PITCHRATE_K = MC_YAWRATE_K: gain on P, I and D."""
    rate_int_lim: float = 0.3
    """MC_RR_INT_LIM = MC_PR_INT_LIM = MC_YR_INT_LIM: integrator limit [normalised torque]."""
    gyro_cutoff_hz: float = 40.0
    """IMU_GYRO_CUTOFF: gyro low-pass [Hz] (first order here; PX4: 2nd-order Butterworth)."""
    dgyro_cutoff_hz: float = 30.0
    """IMU_DGYRO_CUTOFF: angular-acceleration low-pass for the D term [Hz] (first order here)."""
    hover_thrust_param: float = 0.5
    """MPC_THR_HOVER as PX4 advertises it (its default; SIH's true hover is m g / 20 N)."""
    thrust_delay_s: float = 0.1
    """Pure delay of the collective thrust command [s], >= 0. Not from PX4's source: measured on
    PX4 SIH (docs/vehicle_profiles.md: thrust -> vertical acceleration takes SIH_T_TAU plus
    0.10-0.14 s, while roll/pitch show no transport delay), so it is applied to the thrust only,
    outside the attitude loop."""

    ekf_tilt_bias_n_m_s2: float = 0.05
    """Mean tilt error of PX4's attitude estimate over vehicles and flights, as the acceleration
    it leans the thrust further north [m/s^2] (sim_vehicles/physics/px4_estimator.py). These five
    values are the pooled PX4 SIH measurements of docs/real_autopilots_ekf.md (PX4's own logs,
    `tools/real_autopilots.py ekf`), rounded; that page prints them beside these."""
    ekf_tilt_bias_e_m_s2: float = 0.01
    """The same, east [m/s^2]."""
    ekf_tilt_offset_sd_m_s2: float = 0.12
    """Standard deviation of each vehicle's constant offset from that mean, per axis, drawn once
    per vehicle [m/s^2]: the spread of the per-flight means less the part that the wander's own
    sampling over a flight explains."""
    ekf_tilt_wander_m_s2: float = 0.17
    """Standard deviation of the estimate's tilt wander about a flight's mean, per axis [m/s^2]
    (north and east pooled); 0 = no wander."""
    ekf_tilt_wander_time_s: float = 2.8
    """Its 1/e correlation time [s]."""
    ekf_pos_vel_sd_m_s: float = 0.11
    """EKF2's horizontal position error (sim_vehicles/physics/px4_estimator.PositionError): the
    std of the Gauss-Markov velocity error its position integrates, per axis [m/s]; 0 = the
    reported position is the truth. These three values are fitted to PX4 SIH's position error
    against SIH's truth (docs/real_autopilots_sway.md, `tools/real_autopilots.py sway`), rounded;
    that page prints them beside the fit."""
    ekf_pos_vel_time_s: float = 2.5
    """That velocity error's 1/e correlation time [s]."""
    ekf_pos_time_s: float = 2.4
    """Time constant with which the position error is pulled back to the truth [s]."""
    ekf_pos_noise_m: float = 0.0006
    """White noise on each reported position, per axis [m] (the floor of the measured error's
    spectrum above 5 Hz)."""

    def __post_init__(self) -> None:
        _check_fields(
            self,
            positive=(
                "ekf_tilt_wander_time_s", "ekf_pos_vel_time_s", "ekf_pos_time_s", "roll_p_1_s",
                "pitch_p_1_s", "yaw_p_1_s", "yaw_weight", "roll_rate_max_rad_s",
                "pitch_rate_max_rad_s", "yaw_rate_max_rad_s", "rate_k", "gyro_cutoff_hz",
                "dgyro_cutoff_hz", "hover_thrust_param", "ref_w_n_rad_s",
            ),
            non_negative=(
                "ref_ff", "ref_ff_max_rad_s", "thrust_delay_s", "ekf_tilt_wander_m_s2",
                "ekf_tilt_offset_sd_m_s2", "ekf_pos_vel_sd_m_s",
                "ekf_pos_noise_m", "roll_rate_p", "roll_rate_i",
                "roll_rate_d", "pitch_rate_p", "pitch_rate_i", "pitch_rate_d", "yaw_rate_p",
                "yaw_rate_i", "rate_int_lim",
            ),
        )  # fmt: skip
        if self.yaw_weight > 1.0:
            raise ValueError(f"yaw_weight: must be in (0, 1], got {self.yaw_weight!r}")
        if self.ref_ff > 1.0:
            raise ValueError(f"ref_ff: must be in [0, 1], got {self.ref_ff!r}")
        if self.hover_thrust_param >= 1.0:
            raise ValueError(f"hover_thrust_param: must be < 1, got {self.hover_thrust_param!r}")


@dataclass(frozen=True)
class ArduCopterGains:
    """ArduCopter AC_AttitudeControl(_Multi) / AP_MotorsMatrix defaults, with the SITL
    ``copter.parm`` values where it sets them (ATC_RAT_YAW_P/I)."""

    input_tc_s: float = 0.15
    """ATC_INPUT_TC: attitude input shaping time constant [s] (Copter default 0.15)."""
    accel_rp_max_rad_s2: float = math.radians(1100.0)
    """ATC_ACCEL_R_MAX = ATC_ACCEL_P_MAX (110000 cdeg/s^2)."""
    accel_y_max_rad_s2: float = math.radians(270.0)
    """ATC_ACCEL_Y_MAX (27000 cdeg/s^2)."""
    angle_p_1_s: float = 4.5
    """ATC_ANG_RLL_P = ATC_ANG_PIT_P = ATC_ANG_YAW_P [1/s]."""
    rate_rp_p: float = 0.135
    """ATC_RAT_RLL_P = ATC_RAT_PIT_P: motor output per rad/s of rate error."""
    rate_rp_i: float = 0.135
    """ATC_RAT_RLL_I = ATC_RAT_PIT_I."""
    rate_rp_d: float = 0.0036
    """ATC_RAT_RLL_D = ATC_RAT_PIT_D, on the rate error."""
    rate_rp_imax: float = 0.5
    """ATC_RAT_RLL_IMAX."""
    rate_y_p: float = 0.3
    """ATC_RAT_YAW_P (copter.parm)."""
    rate_y_i: float = 0.02
    """ATC_RAT_YAW_I (copter.parm)."""
    rate_d_filter_hz: float = 20.0
    """ATC_RAT_RLL_FLTD: D-term low-pass [Hz] (first order)."""
    angle_boost: bool = True
    """ATC_ANGLE_BOOST: throttle divided by cos(tilt), also for GUIDED real thrust."""
    thr_mix_max: float = 0.5
    """ATC_THR_MIX_MAX: how far the mixer may raise throttle above the request for attitude."""
    yaw_headroom: float = 0.2
    """MOT_YAW_HEADROOM (200 / 1000): yaw output always allowed."""

    def __post_init__(self) -> None:
        for f in fields(self):
            if f.name == "angle_boost":
                if not isinstance(self.angle_boost, bool):
                    raise ValueError(f"angle_boost: must be a boolean, got {self.angle_boost!r}")
        values = [f.name for f in fields(self) if f.name != "angle_boost"]
        for name in values:
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
                raise ValueError(f"{name}: must be a finite number, got {v!r}")
            if v < 0.0:
                raise ValueError(f"{name}: must be >= 0, got {v!r}")
        for name in ("input_tc_s", "accel_rp_max_rad_s2", "accel_y_max_rad_s2", "angle_p_1_s"):
            if getattr(self, name) <= 0.0:
                raise ValueError(f"{name}: must be > 0, got {getattr(self, name)!r}")


InnerLoopGains = Px4Gains | ArduCopterGains


def _sih_airframe() -> VehicleParams:
    """PX4 SIH quadrotor (sih_params.yaml defaults, sih.cpp quadcopter force model).

    Per rotor thrust SIH_T_MAX u (5 N, linear in the actuator output u), roll/pitch arm
    SIH_L_ROLL = SIH_L_PITCH = 0.2 m from the centre line (so 0.2 sqrt 2 on the diagonal),
    yaw torque SIH_Q_MAX u (0.1 N m), SIH_T_TAU 50 ms on u, SIH_KDV linear drag 1 N/(m/s),
    SIH_MASS 1 kg, SIH_IXX/IYY/IZZ 0.025/0.025/0.03 kg m^2. kf and kd are those thrusts over
    w_max^2 (the model's rotor speed is sqrt(u) w_max; SIH has no rotor speed).
    """
    w2 = _ROTOR_SPEED_MAX_RAD_S**2
    return VehicleParams(
        mass_kg=1.0,
        inertia_kg_m2=(0.025, 0.025, 0.03),
        arm_length_m=0.2 * math.sqrt(2.0),
        thrust_factor_n_s2=5.0 / w2,
        torque_factor_n_m_s2=0.1 / w2,
        rotor_speed_min_rad_s=0.0,
        rotor_speed_max_rad_s=_ROTOR_SPEED_MAX_RAD_S,
        motor_time_constant_s=0.05,
        linear_drag_n_s_m=1.0,
    )


SIH_ANGULAR_DAMPING_N_M_S = 0.025
"""SIH_KDW: first-order angular damper torque -KDW omega [N m / (rad/s)]."""

ARDU_SITL_MASS_KG = 3.0
ARDU_SITL_DIAGONAL_M = 0.35
ARDU_SITL_HOVER_THROTTLE = 0.39
ARDU_SITL_DISC_AREA_M2 = 0.385
"""SIM_Frame ``disc_area``: the rotors' total disc area [m^2]."""
ARDU_SITL_MDRAG_COEF = 0.2
"""SIM_Frame ``mdrag_coef``: momentum drag coefficient [-]."""
AIR_DENSITY_KG_M3 = 1.225
"""ISA sea level (SITL takes it at the vehicle's altitude: 3 % less drag at 600 m)."""


def ardu_sitl_momentum_drag_n_s_m() -> float:
    """SITL's momentum drag near hover, linear in velocity (SIM_Motor::calculate_forces): per
    rotor mdrag_coef sqrt(rho A_i) v sqrt(T_i), with A_i = disc_area / 4 and T_i = m g / 4, so
    mdrag_coef sqrt(rho disc_area m g) over the four [N/(m/s)] (~0.75: 0.25 /s on 3 kg). Its
    quadratic body drag (areaCd from SIM_Frame's refSpd/refAngle) adds 0.025 N at 0.5 m/s and
    is left out."""
    m_g = ARDU_SITL_MASS_KG * 9.81
    return ARDU_SITL_MDRAG_COEF * math.sqrt(AIR_DENSITY_KG_M3 * ARDU_SITL_DISC_AREA_M2 * m_g)


def _ardu_sitl_airframe() -> VehicleParams:
    """ArduPilot SITL ``quad`` frame (SIM_Frame.h defaults): 3 kg, 0.35 m diagonal, hover at
    throttle 0.39 (so 4 T_max = m g / 0.39, thrust linear in throttle as MOT_THST_EXPO
    linearises the SITL motors' expo), inertia as SIM_Frame estimates it (Ixx = Iyy =
    m (d/2)^2 / 4, Izz = m (d/2)^2 / 2), rotor yaw torque 0.05 d T_i throttle_i (taken at hover
    throttle), no motor lag (SITL slews 150 /s), momentum drag linear in velocity
    (ardu_sitl_momentum_drag_n_s_m)."""
    r = ARDU_SITL_DIAGONAL_M / 2.0
    m = ARDU_SITL_MASS_KG
    w2 = _ROTOR_SPEED_MAX_RAD_S**2
    t_rotor_max_n = m * 9.81 / ARDU_SITL_HOVER_THROTTLE / 4.0
    return VehicleParams(
        mass_kg=m,
        inertia_kg_m2=(m * 0.25 * r * r, m * 0.25 * r * r, m * 0.5 * r * r),
        arm_length_m=r,
        thrust_factor_n_s2=t_rotor_max_n / w2,
        torque_factor_n_m_s2=0.05 * ARDU_SITL_DIAGONAL_M * ARDU_SITL_HOVER_THROTTLE
        * t_rotor_max_n / w2,
        rotor_speed_min_rad_s=0.0,
        rotor_speed_max_rad_s=_ROTOR_SPEED_MAX_RAD_S,
        motor_time_constant_s=0.0,
        linear_drag_n_s_m=ardu_sitl_momentum_drag_n_s_m(),
    )  # fmt: skip


@dataclass(frozen=True)
class VehicleProfile:
    """A named airframe + inner loop (``gains`` None: the ideal PD loop of attitude_control)."""

    name: ProfileName
    airframe: VehicleParams
    """The profile's airframe; a scenario's or spec's ``params`` override its fields."""
    gains: InnerLoopGains | None
    angular_damping_n_m_s: float = 0.0
    """Plant angular damper -c omega [N m / (rad/s)] (SIH_KDW for px4)."""


def get_profile(name: str) -> VehicleProfile:
    """The profile called ``name`` (ValueError naming the choices otherwise)."""
    if name == "ideal":
        return VehicleProfile("ideal", VehicleParams(), None)
    if name == "px4":
        return VehicleProfile("px4", _sih_airframe(), Px4Gains(), SIH_ANGULAR_DAMPING_N_M_S)
    if name == "arducopter":
        return VehicleProfile("arducopter", _ardu_sitl_airframe(), ArduCopterGains())
    raise ValueError(f"profile: must be one of {', '.join(PROFILE_NAMES)}, got {name!r}")


def check_params(name: str, params: VehicleParams) -> None:
    """Refuse parameters the profile ``name`` cannot fly (ValueError ``"<field>: <rule>"``):
    the realistic inner loops mix for a quad X only."""
    if get_profile(name).gains is not None and params.frame != "quad_x":
        raise ValueError(f"frame: the {name} profile flies quad_x only, got {params.frame!r}")


def advertised_hover_thrust(gains: InnerLoopGains | None, params: VehicleParams) -> float:
    """Hover thrust the autopilot reports (MPC_THR_HOVER / MOT_THST_HOVER) [-].

    ideal: the true hover m g / max thrust. px4: PX4's MPC_THR_HOVER default (PX4 does not learn
    it in offboard attitude control). arducopter: the true hover, which MOT_HOVER_LEARN converges
    to in flight.
    """
    if isinstance(gains, Px4Gains):
        return gains.hover_thrust_param
    return params.hover_thrust_norm


def advertised_params(gains: InnerLoopGains | None) -> dict[str, float]:
    """Inner-loop parameters a real autopilot of the profile's kind lists, by their names and
    in their units (PX4: rad/s gains, deg/s limits; ArduPilot: cdeg/s^2, raw gains)."""
    if isinstance(gains, Px4Gains):
        g = gains
        return {
            "MC_REF_W_N": g.ref_w_n_rad_s,
            "MC_REF_FF": g.ref_ff,
            "MC_REF_FF_MAX": math.degrees(g.ref_ff_max_rad_s),
            "MC_ROLL_P": g.roll_p_1_s,
            "MC_PITCH_P": g.pitch_p_1_s,
            "MC_YAW_P": g.yaw_p_1_s,
            "MC_YAW_WEIGHT": g.yaw_weight,
            "MC_ROLLRATE_MAX": math.degrees(g.roll_rate_max_rad_s),
            "MC_PITCHRATE_MAX": math.degrees(g.pitch_rate_max_rad_s),
            "MC_YAWRATE_MAX": math.degrees(g.yaw_rate_max_rad_s),
            "MC_ROLLRATE_P": g.roll_rate_p,
            "MC_ROLLRATE_I": g.roll_rate_i,
            "MC_ROLLRATE_D": g.roll_rate_d,
            "MC_PITCHRATE_P": g.pitch_rate_p,
            "MC_PITCHRATE_I": g.pitch_rate_i,
            "MC_PITCHRATE_D": g.pitch_rate_d,
            "MC_YAWRATE_P": g.yaw_rate_p,
            "MC_YAWRATE_I": g.yaw_rate_i,
            "MC_AIRMODE": 0.0,
            "SIM_EKF_TILT_N": g.ekf_tilt_bias_n_m_s2,
            "SIM_EKF_TILT_E": g.ekf_tilt_bias_e_m_s2,
            "SIM_EKF_TILT_SD": g.ekf_tilt_wander_m_s2,
            "SIM_EKF_TILT_OFS": g.ekf_tilt_offset_sd_m_s2,
            "SIM_EKF_TILT_T": g.ekf_tilt_wander_time_s,
        }
    if isinstance(gains, ArduCopterGains):
        a = gains
        return {
            "ATC_INPUT_TC": a.input_tc_s,
            "ATC_ACCEL_R_MAX": math.degrees(a.accel_rp_max_rad_s2) * 100.0,
            "ATC_ACCEL_P_MAX": math.degrees(a.accel_rp_max_rad_s2) * 100.0,
            "ATC_ACCEL_Y_MAX": math.degrees(a.accel_y_max_rad_s2) * 100.0,
            "ATC_ANG_RLL_P": a.angle_p_1_s,
            "ATC_ANG_PIT_P": a.angle_p_1_s,
            "ATC_RAT_RLL_P": a.rate_rp_p,
            "ATC_RAT_RLL_I": a.rate_rp_i,
            "ATC_RAT_RLL_D": a.rate_rp_d,
            "ATC_RAT_PIT_P": a.rate_rp_p,
            "ATC_RAT_PIT_I": a.rate_rp_i,
            "ATC_RAT_PIT_D": a.rate_rp_d,
            "ATC_RAT_YAW_P": a.rate_y_p,
            "ATC_RAT_YAW_I": a.rate_y_i,
            "ATC_ANGLE_BOOST": 1.0 if a.angle_boost else 0.0,
            "ATC_THR_MIX_MAX": a.thr_mix_max,
        }
    return {}
