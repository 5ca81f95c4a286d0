"""Physical and inner-loop parameters of one simulated multirotor (Viana et al. 2015, Table I).

Frames: world NED, body FRD. Pure: imports only the standard library.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields
from typing import Literal

Frame = Literal["quad_x", "quad_plus"]
FRAMES: tuple[Frame, ...] = ("quad_x", "quad_plus")


@dataclass(frozen=True)
class VehicleParams:
    """Vehicle constants; every field is validated in ``__post_init__``.

    Defaults are the paper's Table I, except ``thrust_factor_n_s2`` (see below).
    """

    mass_kg: float = 1.0
    """Vehicle mass [kg], > 0 (paper: 1 kg)."""
    g_m_s2: float = 9.81
    """Gravity [m/s^2], > 0 (paper: 9.81)."""
    inertia_kg_m2: tuple[float, float, float] = (1.71e-2, 1.71e-2, 2.86e-2)
    """Principal moments of inertia (Ixx, Iyy, Izz) about body FRD axes [kg m^2], each > 0."""
    arm_length_m: float = 0.2
    """Distance from the centre of mass to each rotor hub [m], > 0 (paper: 0.2 m)."""
    # Source: Table I prints 3.13e-7 N s^2. With that value a 1 kg quad needs
    # sqrt(9.81 / (4 * 3.13e-7)) ~ 2800 rad/s per rotor just to hover, far beyond any small
    # motor. The paper's other values (m, I, l, and the drag factor 7.5e-7) are those of the
    # OS4 quadrotor (Bouabdallah, EPFL), whose thrust factor is 3.13e-5 N s^2: hover at ~280 rad/s.
    # We take the OS4 value and read the paper's exponent as a typo.
    thrust_factor_n_s2: float = 3.13e-5
    """Rotor thrust factor kf [N s^2]: thrust per rotor = kf * w^2, > 0 (OS4 value, see above)."""
    torque_factor_n_m_s2: float = 7.5e-7
    """Rotor drag-torque factor kd [N m s^2]: reaction torque per rotor = kd * w^2, > 0."""
    frame: Frame = "quad_x"
    """Rotor layout: "quad_x" or "quad_plus" (PX4 motor numbering, see attitude_control)."""
    rotor_speed_min_rad_s: float = 50.0
    """Idle rotor speed [rad/s], >= 0 and < rotor_speed_max_rad_s (rotors never stop in flight)."""
    rotor_speed_max_rad_s: float = 450.0
    """Maximum rotor speed [rad/s]; max collective thrust 4 kf w_max^2 (~25.4 N) must exceed m g."""
    motor_time_constant_s: float = 0.01
    """First-order rotor-speed lag [s], >= 0 and <= 1; 0 means rotors follow commands instantly.
    10 ms: a small brushless motor with light props. The paper's MPC weights tolerate only ~30 ms
    of lag between command and acceleration (docs/inner_loop.md), so the inner loop is fast."""
    att_natural_freq_rad_s: float = 60.0
    """Roll/pitch PD loop natural frequency [rad/s], > 0; well above the MPC's position loop
    (paper, Sec IV: "bandwidth significantly larger than the bandwidth of the position control")."""
    att_damping: float = 0.9
    """Roll/pitch PD loop damping ratio [-], > 0 and <= 5."""
    yaw_natural_freq_rad_s: float = 8.0
    """Yaw PD loop natural frequency [rad/s], > 0 (yaw authority is small: kd/kf ~ 2.4 cm)."""
    yaw_damping: float = 0.9
    """Yaw PD loop damping ratio [-], > 0 and <= 5."""
    rate_gain_1_s: float = 20.0
    """Body-rate mode proportional gain on the rate error [1/s], > 0."""
    linear_drag_n_s_m: float = 0.0
    """Translational linear drag [N s/m], >= 0: drag force = -c * vel_ned_m_s (still air)."""
    physics_dt_s: float = 0.002
    """RK4 inner step [s], in (0, 0.02]."""

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            if f.name == "frame":
                if value not in FRAMES:
                    raise ValueError(f"frame: must be one of {FRAMES}, got {value!r}")
                continue
            values = value if isinstance(value, tuple) else (value,)
            if f.name == "inertia_kg_m2" and len(values) != 3:
                raise ValueError(f"inertia_kg_m2: must have 3 elements, got {len(values)}")
            for v in values:
                if isinstance(v, bool) or not isinstance(v, int | float):
                    raise ValueError(f"{f.name}: must be a real number, got {v!r}")
                if not math.isfinite(v):
                    raise ValueError(f"{f.name}: must be finite, got {v!r}")
        positive = (
            "mass_kg",
            "g_m_s2",
            "arm_length_m",
            "thrust_factor_n_s2",
            "torque_factor_n_m_s2",
            "rotor_speed_max_rad_s",
            "att_natural_freq_rad_s",
            "att_damping",
            "yaw_natural_freq_rad_s",
            "yaw_damping",
            "rate_gain_1_s",
        )
        for name in positive:
            if getattr(self, name) <= 0.0:
                raise ValueError(f"{name}: must be > 0, got {getattr(self, name)!r}")
        for i, v in enumerate(self.inertia_kg_m2):
            if v <= 0.0:
                raise ValueError(f"inertia_kg_m2: element {i} must be > 0, got {v!r}")
        for name in ("att_damping", "yaw_damping"):
            if getattr(self, name) > 5.0:
                raise ValueError(f"{name}: must be <= 5, got {getattr(self, name)!r}")
        for name in ("rotor_speed_min_rad_s", "linear_drag_n_s_m", "motor_time_constant_s"):
            if getattr(self, name) < 0.0:
                raise ValueError(f"{name}: must be >= 0, got {getattr(self, name)!r}")
        if self.motor_time_constant_s > 1.0:
            raise ValueError(
                f"motor_time_constant_s: must be <= 1 s, got {self.motor_time_constant_s!r}"
            )
        if self.rotor_speed_min_rad_s >= self.rotor_speed_max_rad_s:
            raise ValueError(
                f"rotor_speed_min_rad_s: must be < rotor_speed_max_rad_s "
                f"({self.rotor_speed_max_rad_s!r}), got {self.rotor_speed_min_rad_s!r}"
            )
        weight_n = self.mass_kg * self.g_m_s2
        if self.max_thrust_n <= weight_n:
            raise ValueError(
                f"rotor_speed_max_rad_s: hover impossible, max thrust 4 kf w_max^2 = "
                f"{self.max_thrust_n:.4g} N <= m g = {weight_n:.4g} N"
            )
        if self.min_thrust_n >= weight_n:
            raise ValueError(
                f"rotor_speed_min_rad_s: idle thrust 4 kf w_min^2 = {self.min_thrust_n:.4g} N "
                f">= m g = {weight_n:.4g} N, the vehicle could never descend"
            )
        if not 0.0 < self.physics_dt_s <= 0.02:
            raise ValueError(f"physics_dt_s: must be in (0, 0.02] s, got {self.physics_dt_s!r}")

    @property
    def max_thrust_n(self) -> float:
        """Maximum collective thrust 4 kf w_max^2 [N]."""
        return 4.0 * self.thrust_factor_n_s2 * self.rotor_speed_max_rad_s**2

    @property
    def min_thrust_n(self) -> float:
        """Idle collective thrust 4 kf w_min^2 [N] (all rotors at minimum speed)."""
        return 4.0 * self.thrust_factor_n_s2 * self.rotor_speed_min_rad_s**2

    @property
    def hover_thrust_norm(self) -> float:
        """Normalised collective thrust that balances gravity: m g / max_thrust_n [-]."""
        return self.mass_kg * self.g_m_s2 / self.max_thrust_n

    @property
    def hover_rotor_speed_rad_s(self) -> float:
        """Rotor speed at which four rotors carry m g: sqrt(m g / (4 kf)) [rad/s]."""
        return math.sqrt(self.mass_kg * self.g_m_s2 / (4.0 * self.thrust_factor_n_s2))
