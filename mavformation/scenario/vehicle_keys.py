"""The vehicle keys of a scenario file, described without the simulator.

``[vehicle_defaults]`` and ``[[vehicles]].params`` name fields of the simulator's
``sim_vehicles.physics.params.VehicleParams``; ``profile`` names one of its vehicle profiles.
The code that flies loads scenarios too (``mavformation agent``) and must not need the
simulator, so the scenario holds what the file gives: each key's value, type-checked here, and
``None`` where the profile's airframe applies. The simulator's side
(``mavformation.scenario.airframes``) merges the values over the profile's airframe and checks
the physics; tests/test_rooms.py checks that these keys and types are ``VehicleParams``' own.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any, Literal

ProfileName = Literal["ideal", "px4", "arducopter"]
PROFILE_NAMES: tuple[ProfileName, ...] = ("ideal", "px4", "arducopter")
DEFAULT_PROFILE: ProfileName = "ideal"
Frame = Literal["quad_x", "quad_plus"]


@dataclass(frozen=True)
class VehicleParamValues:
    """The ``VehicleParams`` fields a scenario sets (units in the names; rules, defaults and
    sources: sim_vehicles/physics/params.py); ``None``: the vehicle profile's value."""

    mass_kg: float | None = None
    g_m_s2: float | None = None
    inertia_kg_m2: tuple[float, float, float] | None = None
    arm_length_m: float | None = None
    thrust_factor_n_s2: float | None = None
    torque_factor_n_m_s2: float | None = None
    frame: Frame | None = None
    rotor_speed_min_rad_s: float | None = None
    rotor_speed_max_rad_s: float | None = None
    motor_time_constant_s: float | None = None
    att_natural_freq_rad_s: float | None = None
    att_damping: float | None = None
    yaw_natural_freq_rad_s: float | None = None
    yaw_damping: float | None = None
    rate_gain_1_s: float | None = None
    linear_drag_n_s_m: float | None = None
    physics_dt_s: float | None = None

    def given(self) -> dict[str, Any]:
        """The fields the file sets, by name."""
        return {
            f.name: getattr(self, f.name)
            for f in dataclasses.fields(self)
            if getattr(self, f.name) is not None
        }
