"""Disturbance forces: values at chosen times, validation, effect on a hovering vehicle."""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import pytest

from sim_vehicles.physics.airframe import Airframe
from sim_vehicles.physics.attitude_control import AttitudeThrustCmd
from sim_vehicles.physics.disturbance import Disturbance, GustForce, RampForce, StepForce, force_at
from sim_vehicles.physics.params import VehicleParams


def test_step_force_window_is_half_open() -> None:
    d = StepForce((0.0, -1.2, 0.0), start_s=5.0, end_s=8.0)
    assert force_at([d], 4.999).tolist() == [0.0, 0.0, 0.0]
    assert force_at([d], 5.0).tolist() == [0.0, -1.2, 0.0]
    assert force_at([d], 7.999).tolist() == [0.0, -1.2, 0.0]
    assert force_at([d], 8.0).tolist() == [0.0, 0.0, 0.0]
    forever = StepForce((1.0, 2.0, 3.0), start_s=0.0)
    assert force_at([forever], 1e9).tolist() == [1.0, 2.0, 3.0]


def test_ramp_force_rises_linearly_then_holds() -> None:
    d = RampForce((2.0, 0.0, -4.0), start_s=1.0, ramp_s=2.0, end_s=10.0)
    np.testing.assert_allclose(force_at([d], 0.5), [0.0, 0.0, 0.0], atol=0)
    np.testing.assert_allclose(force_at([d], 1.0), [0.0, 0.0, 0.0], atol=1e-15)
    np.testing.assert_allclose(force_at([d], 2.0), [1.0, 0.0, -2.0], rtol=1e-15)
    np.testing.assert_allclose(force_at([d], 2.5), [1.5, 0.0, -3.0], rtol=1e-15)
    np.testing.assert_allclose(force_at([d], 3.0), [2.0, 0.0, -4.0], rtol=1e-15)
    np.testing.assert_allclose(force_at([d], 9.0), [2.0, 0.0, -4.0], rtol=1e-15)
    assert force_at([d], 10.0).tolist() == [0.0, 0.0, 0.0]


def test_gust_force_is_a_sinusoid_from_its_start() -> None:
    d = GustForce((0.0, 1.0, 0.5), frequency_hz=0.5, start_s=2.0, phase_rad=0.0)
    np.testing.assert_allclose(force_at([d], 1.9), [0.0, 0.0, 0.0], atol=0)
    np.testing.assert_allclose(force_at([d], 2.0), [0.0, 0.0, 0.0], atol=1e-15)
    np.testing.assert_allclose(force_at([d], 2.5), [0.0, 1.0, 0.5], atol=1e-15)  # quarter period
    np.testing.assert_allclose(force_at([d], 3.5), [0.0, -1.0, -0.5], atol=1e-12)  # 3/4
    shifted = GustForce((1.0, 0.0, 0.0), frequency_hz=1.0, start_s=0.0, phase_rad=math.pi / 2)
    np.testing.assert_allclose(force_at([shifted], 0.0), [1.0, 0.0, 0.0], atol=1e-15)


def test_force_at_sums_and_has_shape_3() -> None:
    ds: list[Disturbance] = [
        StepForce((1.0, 0.0, 0.0), 0.0),
        RampForce((0.0, 2.0, 0.0), 0.0, ramp_s=1.0),
        GustForce((0.0, 0.0, 1.0), 0.25, 0.0),
    ]
    f = force_at(ds, 1.0)
    assert f.shape == (3,) and f.dtype == np.float64
    np.testing.assert_allclose(f, [1.0, 2.0, 1.0], atol=1e-15)
    assert force_at([], 3.0).tolist() == [0.0, 0.0, 0.0]


@pytest.mark.parametrize(
    ("cls", "kwargs", "field"),
    [
        (StepForce, {"force_ned_n": (0.0, math.nan, 0.0), "start_s": 0.0}, "force_ned_n"),
        (StepForce, {"force_ned_n": (0.0, 1.0), "start_s": 0.0}, "force_ned_n"),
        (StepForce, {"force_ned_n": (0.0, 1.0, 0.0), "start_s": 2.0, "end_s": 2.0}, "end_s"),
        (StepForce, {"force_ned_n": (0.0, 1.0, 0.0), "start_s": math.inf}, "start_s"),
        (StepForce, {"force_ned_n": (0.0, 1.0, 0.0), "start_s": 0.0, "end_s": math.nan}, "end_s"),
        (RampForce, {"force_ned_n": (1.0, 0.0, 0.0), "start_s": 0.0, "ramp_s": 0.0}, "ramp_s"),
        (
            RampForce,
            {"force_ned_n": (1.0, 0.0, 0.0), "start_s": 3.0, "ramp_s": 1.0, "end_s": 1.0},
            "end_s",
        ),
        (
            GustForce,
            {"amplitude_ned_n": (1.0, 0.0, 0.0), "frequency_hz": 0.0, "start_s": 0.0},
            "frequency_hz",
        ),
        (
            GustForce,
            {"amplitude_ned_n": (math.inf, 0.0, 0.0), "frequency_hz": 1.0, "start_s": 0.0},
            "amplitude_ned_n",
        ),
        (
            GustForce,
            {
                "amplitude_ned_n": (1.0, 0.0, 0.0),
                "frequency_hz": 1.0,
                "start_s": 0.0,
                "phase_rad": math.nan,
            },
            "phase_rad",
        ),
    ],
)
def test_validation_names_the_field(cls: Any, kwargs: dict[str, Any], field: str) -> None:
    with pytest.raises(ValueError, match=f"^{field}:"):
        cls(**kwargs)


def test_constant_lateral_force_on_hovering_vehicle_gives_f_over_m() -> None:
    """1 N East on a 1 kg vehicle commanded to hover level: a_y = 1 m/s^2, y = t^2 / 2.

    The force acts at the centre of mass, so the attitude stays level and altitude holds;
    tolerance 1e-9 m is rounding only (RK4 is exact for a constant acceleration)."""
    p = VehicleParams()
    a = Airframe(p, pos_ned_m=(0.0, 0.0, -10.0))
    cmd = AttitudeThrustCmd((1.0, 0.0, 0.0, 0.0), p.hover_thrust_norm)
    force = StepForce((0.0, 1.0, 0.0), start_s=0.0)
    for _ in range(100):
        a.step(cmd, 0.02, force_at([force], a.t_s))
    s = a.state
    assert a.t_s == pytest.approx(2.0)
    np.testing.assert_allclose(s.pos_ned_m, [0.0, 0.5 * 2.0**2, -10.0], atol=1e-9)
    np.testing.assert_allclose(s.vel_ned_m_s, [0.0, 2.0, 0.0], atol=1e-9)
    np.testing.assert_allclose(a.accel_ned_m_s2, [0.0, 1.0, -9.81], atol=1e-9)
