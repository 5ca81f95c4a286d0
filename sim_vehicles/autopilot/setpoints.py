"""Validation of SET_ATTITUDE_TARGET payloads into typed setpoints (pure).

Accepted: attitude + thrust (ATTITUDE_IGNORE clear; body-rate fields then ignored) and
body rates + thrust (ATTITUDE_IGNORE set, all three rate-ignore bits clear). THRUST_BODY_SET
is refused: the pymavlink dialect in use has no ``thrust_body`` field, so it cannot be honoured.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

from sim_vehicles.autopilot.rotations import Quat, Vec3, quat_norm, quat_normalized

BODY_ROLL_RATE_IGNORE = 1
BODY_PITCH_RATE_IGNORE = 2
BODY_YAW_RATE_IGNORE = 4
THRUST_BODY_SET = 32
THROTTLE_IGNORE = 64
ATTITUDE_IGNORE = 128
RATES_IGNORE = BODY_ROLL_RATE_IGNORE | BODY_PITCH_RATE_IGNORE | BODY_YAW_RATE_IGNORE
KNOWN_BITS = RATES_IGNORE | THRUST_BODY_SET | THROTTLE_IGNORE | ATTITUDE_IGNORE
QUAT_NORM_TOL = 1e-3


@dataclass(frozen=True)
class AttitudeSetpoint:
    """Attitude NED->FRD (unit, w >= 0) and raw thrust in 0..1 (meaning: SIM_THR_SEMANTIC)."""

    q_ned_frd: Quat
    thrust: float
    time_boot_ms: int


@dataclass(frozen=True)
class RatesSetpoint:
    """Body rates [rad/s, FRD] and raw thrust in 0..1."""

    rates_frd_rad_s: Vec3
    thrust: float
    time_boot_ms: int


Setpoint = AttitudeSetpoint | RatesSetpoint


class SetpointRejected(ValueError):
    """Rejected setpoint; ``kind`` is the counter key, the message is for a person."""

    def __init__(self, kind: str, message: str) -> None:
        super().__init__(message)
        self.kind = kind


def validate_attitude_target(
    time_boot_ms: int,
    type_mask: int,
    q: Sequence[float],
    body_rates_frd_rad_s: Sequence[float],
    thrust: float,
) -> Setpoint:
    """Typed setpoint from SET_ATTITUDE_TARGET fields, or raise SetpointRejected."""
    values = [*q, *body_rates_frd_rad_s, thrust]
    if not all(math.isfinite(v) for v in values):
        raise SetpointRejected("setpoint_nonfinite", "Setpoint rejected: NaN/inf field")
    if type_mask & ~KNOWN_BITS:
        raise SetpointRejected(
            "setpoint_type_mask_unsupported",
            f"Setpoint rejected: type_mask bits 0x{type_mask & ~KNOWN_BITS:x} unknown",
        )
    if type_mask & THROTTLE_IGNORE:
        raise SetpointRejected("setpoint_throttle_ignored", "Setpoint rejected: throttle ignored")
    if type_mask & THRUST_BODY_SET:
        raise SetpointRejected(
            "setpoint_type_mask_unsupported",
            "Setpoint rejected: thrust_body unsupported",
        )
    if not 0.0 <= thrust <= 1.0:
        raise SetpointRejected(
            "setpoint_thrust_range", f"Setpoint rejected: thrust {thrust:g} not in 0..1"
        )
    if type_mask & ATTITUDE_IGNORE:
        if type_mask & RATES_IGNORE:
            raise SetpointRejected(
                "setpoint_type_mask_contradictory",
                "Setpoint rejected: attitude ignored without all three body rates",
            )
        r = body_rates_frd_rad_s
        return RatesSetpoint((float(r[0]), float(r[1]), float(r[2])), float(thrust), time_boot_ms)
    qt = (float(q[0]), float(q[1]), float(q[2]), float(q[3]))
    n = quat_norm(qt)
    if abs(n - 1.0) > QUAT_NORM_TOL:
        raise SetpointRejected("setpoint_quat_norm", f"Setpoint rejected: |q| = {n:.6g}, not unit")
    return AttitudeSetpoint(quat_normalized(qt), float(thrust), time_boot_ms)
