"""VehicleParams: defaults, derived quantities, and one test per validation rule."""

from __future__ import annotations

import math
from typing import Any

import pytest

from sim_vehicles.physics.params import VehicleParams


def test_defaults_are_table_i_with_os4_thrust_factor() -> None:
    p = VehicleParams()
    assert p.mass_kg == 1.0
    assert p.inertia_kg_m2 == (1.71e-2, 1.71e-2, 2.86e-2)
    assert p.arm_length_m == 0.2
    assert p.thrust_factor_n_s2 == 3.13e-5
    assert p.torque_factor_n_m_s2 == 7.5e-7


def test_max_thrust_and_hover_thrust_norm_formulas() -> None:
    p = VehicleParams()
    assert p.max_thrust_n == pytest.approx(4 * 3.13e-5 * 450.0**2, rel=1e-15)
    assert p.max_thrust_n == pytest.approx(25.353, abs=1e-3)
    assert p.hover_thrust_norm == pytest.approx(1.0 * 9.81 / p.max_thrust_n, rel=1e-15)
    q = VehicleParams(mass_kg=1.5, g_m_s2=9.8, rotor_speed_max_rad_s=500.0)
    assert q.hover_thrust_norm == pytest.approx(1.5 * 9.8 / (4 * 3.13e-5 * 500.0**2), rel=1e-15)
    # Four rotors at hover speed carry the weight exactly.
    assert 4 * p.thrust_factor_n_s2 * p.hover_rotor_speed_rad_s**2 == pytest.approx(9.81)


@pytest.mark.parametrize(
    ("kwargs", "field", "fragment"),
    [
        ({"mass_kg": 0.0}, "mass_kg", "> 0"),
        ({"mass_kg": -1.0}, "mass_kg", "> 0"),
        ({"mass_kg": math.nan}, "mass_kg", "finite"),
        ({"g_m_s2": math.inf}, "g_m_s2", "finite"),
        ({"g_m_s2": 0.0}, "g_m_s2", "> 0"),
        ({"mass_kg": "1"}, "mass_kg", "real number"),
        ({"mass_kg": True}, "mass_kg", "real number"),
        ({"inertia_kg_m2": (1e-2, 1e-2)}, "inertia_kg_m2", "3 elements"),
        ({"inertia_kg_m2": (1e-2, 0.0, 1e-2)}, "inertia_kg_m2", "element 1"),
        ({"inertia_kg_m2": (1e-2, 1e-2, math.nan)}, "inertia_kg_m2", "finite"),
        ({"arm_length_m": 0.0}, "arm_length_m", "> 0"),
        ({"thrust_factor_n_s2": -3e-5}, "thrust_factor_n_s2", "> 0"),
        ({"torque_factor_n_m_s2": 0.0}, "torque_factor_n_m_s2", "> 0"),
        ({"frame": "hexa_x"}, "frame", "one of"),
        ({"rotor_speed_min_rad_s": -1.0}, "rotor_speed_min_rad_s", ">= 0"),
        ({"rotor_speed_min_rad_s": 450.0}, "rotor_speed_min_rad_s", "< rotor_speed_max"),
        ({"rotor_speed_min_rad_s": 500.0}, "rotor_speed_min_rad_s", "< rotor_speed_max"),
        ({"rotor_speed_min_rad_s": 290.0}, "rotor_speed_min_rad_s", "never descend"),
        ({"rotor_speed_max_rad_s": 0.0}, "rotor_speed_max_rad_s", "> 0"),
        ({"rotor_speed_max_rad_s": 270.0}, "rotor_speed_max_rad_s", "hover impossible"),
        ({"mass_kg": 2.6}, "rotor_speed_max_rad_s", "hover impossible"),
        ({"thrust_factor_n_s2": 3.13e-7}, "rotor_speed_max_rad_s", "hover impossible"),
        ({"motor_time_constant_s": -0.01}, "motor_time_constant_s", ">= 0"),
        ({"motor_time_constant_s": 2.0}, "motor_time_constant_s", "<= 1"),
        ({"att_natural_freq_rad_s": 0.0}, "att_natural_freq_rad_s", "> 0"),
        ({"att_damping": -0.5}, "att_damping", "> 0"),
        ({"att_damping": 6.0}, "att_damping", "<= 5"),
        ({"yaw_natural_freq_rad_s": -8.0}, "yaw_natural_freq_rad_s", "> 0"),
        ({"yaw_damping": 0.0}, "yaw_damping", "> 0"),
        ({"yaw_damping": 10.0}, "yaw_damping", "<= 5"),
        ({"rate_gain_1_s": 0.0}, "rate_gain_1_s", "> 0"),
        ({"linear_drag_n_s_m": -0.1}, "linear_drag_n_s_m", ">= 0"),
        ({"physics_dt_s": 0.0}, "physics_dt_s", "(0, 0.02]"),
        ({"physics_dt_s": -0.001}, "physics_dt_s", "(0, 0.02]"),
        ({"physics_dt_s": 0.021}, "physics_dt_s", "(0, 0.02]"),
    ],
)
def test_each_rule_raises_naming_the_field(
    kwargs: dict[str, Any], field: str, fragment: str
) -> None:
    with pytest.raises(ValueError) as info:
        VehicleParams(**kwargs)
    message = str(info.value)
    assert message.startswith(f"{field}:"), message
    assert fragment in message, message


def test_boundary_values_are_accepted() -> None:
    VehicleParams(physics_dt_s=0.02)
    VehicleParams(motor_time_constant_s=0.0, rotor_speed_min_rad_s=0.0, linear_drag_n_s_m=0.5)
    VehicleParams(frame="quad_plus")


def test_params_are_frozen_and_hashable() -> None:
    p = VehicleParams()
    with pytest.raises(AttributeError):
        p.mass_kg = 2.0  # type: ignore[misc]
    assert hash(p) == hash(VehicleParams())
