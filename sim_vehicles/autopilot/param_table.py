"""The MAVLink parameter table of one simulated vehicle (pure: no sockets, no codec).

Values are stored as Python floats/ints; on the wire every PARAM_VALUE carries a float32.
Integer parameters use PX4's *bytewise* encoding (the int32 bit pattern reinterpreted as the
float's bytes; AUTOPILOT_VERSION advertises MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE), so
that QGroundControl, which treats a MAV_AUTOPILOT_PX4 vehicle that way, shows them right.
"""

from __future__ import annotations

import math
import struct
from collections.abc import Callable
from dataclasses import dataclass

from mavlink_common.geo import GeoPoint
from sim_vehicles.physics.profiles import InnerLoopGains, Px4Gains, advertised_params

PARAM_TYPE_INT32 = 6  # MAV_PARAM_TYPE_INT32
PARAM_TYPE_REAL32 = 9  # MAV_PARAM_TYPE_REAL32


@dataclass(frozen=True)
class ParamSpec:
    """One parameter: name (<= 16 chars), type, default, inclusive range, description."""

    name: str
    param_type: int
    default: float
    min_value: float
    max_value: float
    description: str
    read_only: bool = False


class ParamError(ValueError):
    """A PARAM_SET that must be refused; the message is for a person (sent as STATUSTEXT)."""


def encode_wire_value(spec: ParamSpec, value: float) -> float:
    """Value as the float32 carried in PARAM_VALUE / PARAM_SET (bytewise for integers)."""
    if spec.param_type == PARAM_TYPE_INT32:
        result: float = struct.unpack("<f", struct.pack("<i", int(value)))[0]
        return result
    return float(value)


def decode_wire_value(param_type: int, wire_value: float) -> float:
    """Inverse of :func:`encode_wire_value` for a received PARAM_SET."""
    if param_type == PARAM_TYPE_INT32:
        result: int = struct.unpack("<i", struct.pack("<f", wire_value))[0]
        return float(result)
    return float(wire_value)


class ParamTable:
    """Ordered parameters with validation; ``on_change`` hooks run after a successful set."""

    def __init__(self, specs: list[ParamSpec]) -> None:
        names = [s.name for s in specs]
        if len(set(names)) != len(names):
            raise ValueError("duplicate parameter names")
        for s in specs:
            if len(s.name) > 16:
                raise ValueError(f"parameter name {s.name!r} longer than 16 characters")
            if not s.min_value <= s.default <= s.max_value:
                raise ValueError(
                    f"{s.name}: default {s.default} outside [{s.min_value}, {s.max_value}]"
                )
        self._specs = list(specs)
        self._index = {s.name: i for i, s in enumerate(specs)}
        self._values: dict[str, float] = {s.name: float(s.default) for s in specs}
        self._hooks: dict[str, list[Callable[[float], None]]] = {}

    def __len__(self) -> int:
        return len(self._specs)

    def __contains__(self, name: object) -> bool:
        return name in self._index

    def spec(self, name: str) -> ParamSpec:
        """Spec of ``name`` (KeyError if absent)."""
        return self._specs[self._index[name]]

    def spec_at(self, index: int) -> ParamSpec:
        """Spec at ``index`` (IndexError if out of range)."""
        if not 0 <= index < len(self._specs):
            raise IndexError(index)
        return self._specs[index]

    def index_of(self, name: str) -> int:
        """Position of ``name`` in the list (PARAM_VALUE.param_index)."""
        return self._index[name]

    def names(self) -> list[str]:
        """All names in table order."""
        return [s.name for s in self._specs]

    def get(self, name: str) -> float:
        """Current value."""
        return self._values[name]

    def on_change(self, name: str, hook: Callable[[float], None]) -> None:
        """Call ``hook(new_value)`` after each successful set of ``name``."""
        self._hooks.setdefault(name, []).append(hook)

    def set(self, name: str, value: float, *, internal: bool = False) -> float:
        """Validate and store ``value``; returns the stored value. ``internal`` bypasses
        read-only (the vehicle itself updating a derived value). Raises ParamError."""
        if name not in self._index:
            raise ParamError(f"unknown parameter {name!r}")
        spec = self.spec(name)
        if spec.read_only and not internal:
            raise ParamError(f"{name} is read-only")
        if not math.isfinite(value):
            raise ParamError(f"{name}: value {value} is not finite")
        if spec.param_type == PARAM_TYPE_INT32 and value != int(value):
            raise ParamError(f"{name}: integer parameter, got {value}")
        if not spec.min_value <= value <= spec.max_value:
            raise ParamError(f"{name}: {value:g} outside [{spec.min_value:g}, {spec.max_value:g}]")
        self._values[name] = float(value)
        for hook in self._hooks.get(name, []):
            hook(float(value))
        return float(value)


# Offboard-loss actions (COM_OBL_ACT). Our numbering, NOT PX4's COM_OBL_RC_ACT numbering.
OBL_ACT_HOLD = 0
OBL_ACT_LAND = 1
OBL_ACT_DISARM = 2

# Thrust semantics of SET_ATTITUDE_TARGET.thrust (SIM_THR_SEMANTIC).
THR_PX4_NORMALIZED = 0
THR_ARDU_CLIMB_RATE = 1
THR_ARDU_REAL_THRUST = 2

INT32_MAX = 2**31 - 1


def default_param_specs(
    sysid: int, hover_thrust_norm: float, lat_deg: float, lon_deg: float, alt_m: float
) -> list[ParamSpec]:
    """The parameter table of one vehicle (see docs/mavlink.md for the meaning of each)."""
    i, f = PARAM_TYPE_INT32, PARAM_TYPE_REAL32
    return [
        ParamSpec("MAV_SYS_ID", i, sysid, 1, 254, "MAVLink system id (set at start)", True),
        ParamSpec("MAV_COMP_ID", i, 1, 1, 1, "MAVLink component id", True),
        ParamSpec(
            "MPC_THR_HOVER",
            f,
            hover_thrust_norm,
            0.05,
            0.95,
            "Hover thrust [0..1]; thrust scale: thrust_n = thrust * m g / MPC_THR_HOVER",
        ),
        ParamSpec(
            "MOT_THST_HOVER",
            f,
            hover_thrust_norm,
            0.05,
            0.95,
            "ArduPilot name of MPC_THR_HOVER (alias; setting either sets both)",
        ),
        ParamSpec(
            "SIM_THR_SEMANTIC",
            i,
            THR_PX4_NORMALIZED,
            0,
            2,
            "thrust meaning: 0 PX4 normalized, 1 ArduPilot climb rate, 2 ArduPilot real",
        ),
        ParamSpec("COM_OF_LOSS_T", f, 1.0, 0.05, 60.0, "Offboard setpoint loss timeout [s]"),
        ParamSpec("COM_OBL_ACT", i, OBL_ACT_HOLD, 0, 2, "Offboard loss: 0 hold, 1 land, 2 disarm"),
        ParamSpec("MIS_TAKEOFF_ALT", f, 2.5, 0.5, 100.0, "Default takeoff height [m]"),
        ParamSpec("MPC_LAND_SPEED", f, 0.7, 0.2, 3.0, "Descent speed in LAND [m/s]"),
        ParamSpec("COM_DISARM_LAND", f, 2.0, -1.0, 20.0, "Disarm after landing [s]; <0 never"),
        ParamSpec(
            "SIM_HOME_LAT",
            i,
            round(lat_deg * 1e7),
            -900000000,
            900000000,
            "Origin/home latitude [1e-7 deg]",
        ),
        ParamSpec(
            "SIM_HOME_LON",
            i,
            round(lon_deg * 1e7),
            -1800000000,
            1800000000,
            "Origin/home longitude [1e-7 deg]",
        ),
        ParamSpec("SIM_HOME_ALT", f, alt_m, -500.0, 9000.0, "Origin/home altitude AMSL [m]"),
        ParamSpec("SIM_DIST_FX", f, 0.0, -50.0, 50.0, "Disturbance force north [N], live"),
        ParamSpec("SIM_DIST_FY", f, 0.0, -50.0, 50.0, "Disturbance force east [N], live"),
        ParamSpec("SIM_DIST_FZ", f, 0.0, -50.0, 50.0, "Disturbance force down [N], live"),
        ParamSpec("SIM_RATE_LPOS", f, 50.0, 0.0, 50.0, "API link LOCAL_POSITION_NED [Hz]"),
        ParamSpec("SIM_RATE_ATT", f, 50.0, 0.0, 50.0, "API link ATTITUDE(_QUATERNION) [Hz]"),
        ParamSpec("SIM_RATE_GPOS", f, 10.0, 0.0, 50.0, "API link GLOBAL_POSITION_INT [Hz]"),
        ParamSpec("SIM_RATE_GCS", f, 10.0, 0.0, 50.0, "GCS link position/attitude streams [Hz]"),
        ParamSpec("SIM_LOCKSTEP", i, 0, 0, 1, "1 if this vehicle runs in lockstep", True),
        ParamSpec("SIM_STEP_MS", i, 20, 1, 1000, "Control step [ms]", True),
    ]


# PX4 parameters that map one to one onto a Px4Gains field: name -> (field, field per unit, min,
# max), ranges from PX4's parameter files (lower bounds > 0 where the controller divides).
PX4_LIVE_PARAMS: dict[str, tuple[str, float, float, float]] = {
    "MC_REF_W_N": ("ref_w_n_rad_s", 1.0, 1.0, 200.0),
    "MC_REF_FF": ("ref_ff", 1.0, 0.0, 1.0),
    "MC_REF_FF_MAX": ("ref_ff_max_rad_s", math.pi / 180.0, 0.0, 1800.0),
    "MC_ROLL_P": ("roll_p_1_s", 1.0, 0.01, 12.0),
    "MC_PITCH_P": ("pitch_p_1_s", 1.0, 0.01, 12.0),
    "MC_YAW_P": ("yaw_p_1_s", 1.0, 0.01, 5.0),
    "MC_YAW_WEIGHT": ("yaw_weight", 1.0, 0.01, 1.0),
    "MC_ROLLRATE_MAX": ("roll_rate_max_rad_s", math.pi / 180.0, 1.0, 1800.0),
    "MC_PITCHRATE_MAX": ("pitch_rate_max_rad_s", math.pi / 180.0, 1.0, 1800.0),
    "MC_YAWRATE_MAX": ("yaw_rate_max_rad_s", math.pi / 180.0, 1.0, 1800.0),
    "MC_ROLLRATE_P": ("roll_rate_p", 1.0, 0.0, 0.5),
    "MC_ROLLRATE_I": ("roll_rate_i", 1.0, 0.0, 1.0),
    "MC_ROLLRATE_D": ("roll_rate_d", 1.0, 0.0, 0.01),
    "MC_PITCHRATE_P": ("pitch_rate_p", 1.0, 0.0, 0.6),
    "MC_PITCHRATE_I": ("pitch_rate_i", 1.0, 0.0, 1.0),
    "MC_PITCHRATE_D": ("pitch_rate_d", 1.0, 0.0, 0.01),
    "MC_YAWRATE_P": ("yaw_rate_p", 1.0, 0.0, 0.6),
    "MC_YAWRATE_I": ("yaw_rate_i", 1.0, 0.0, 1.0),
    # Not PX4's: the px4 profile's estimator tilt error (px4_estimator.py), SIM_* as our own
    "SIM_EKF_TILT_N": ("ekf_tilt_bias_n_m_s2", 1.0, -2.0, 2.0),
    "SIM_EKF_TILT_E": ("ekf_tilt_bias_e_m_s2", 1.0, -2.0, 2.0),
    "SIM_EKF_TILT_SD": ("ekf_tilt_wander_m_s2", 1.0, 0.0, 2.0),
    "SIM_EKF_TILT_OFS": ("ekf_tilt_offset_sd_m_s2", 1.0, 0.0, 2.0),
    "SIM_EKF_TILT_T": ("ekf_tilt_wander_time_s", 1.0, 0.01, 60.0),
}


def profile_param_specs(gains: InnerLoopGains | None) -> list[ParamSpec]:
    """The inner-loop parameters a real autopilot of the profile's kind lists (PX4: settable,
    live, see PX4_LIVE_PARAMS; MC_AIRMODE and every ArduCopter one read-only: the model has no
    other setting of them)."""
    out = []
    for name, value in advertised_params(gains).items():
        live = isinstance(gains, Px4Gains) and name in PX4_LIVE_PARAMS
        if live:
            _, _, lo, hi = PX4_LIVE_PARAMS[name]
        else:
            lo, hi = value, value
        ptype = PARAM_TYPE_INT32 if name in ("MC_AIRMODE", "ATC_ANGLE_BOOST") else PARAM_TYPE_REAL32
        out.append(ParamSpec(name, ptype, value, lo, hi, "inner loop (profile)", not live))
    return out


def vehicle_param_table(
    sysid: int,
    hover_thrust_norm: float,
    origin: GeoPoint,
    gains: InnerLoopGains | None,
    step_s: float,
) -> ParamTable:
    """One vehicle's table: the common parameters (origin ``origin``, control step ``step_s``)
    and its profile's."""
    specs = default_param_specs(
        sysid, hover_thrust_norm, origin.lat_deg, origin.lon_deg, origin.alt_m
    )
    table = ParamTable(specs + profile_param_specs(gains))
    table.set("SIM_STEP_MS", round(step_s * 1000), internal=True)
    return table
