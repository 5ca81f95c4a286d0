"""Property tests: invariants over random commanded attitudes (tilt <= 30 deg) and thrusts."""

from __future__ import annotations

import math

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from sim_vehicles.physics.airframe import Airframe
from sim_vehicles.physics.attitude_control import AttitudeThrustCmd
from sim_vehicles.physics.params import VehicleParams

P = VehicleParams()


def _tilt_yaw_q(tilt: float, direction: float, yaw: float) -> tuple[float, float, float, float]:
    """q = q_yaw(yaw) (x) q_tilt: tilt [rad] about the horizontal body axis at `direction`."""
    ct, st_ = math.cos(tilt / 2), math.sin(tilt / 2)
    tw, tx, ty = ct, st_ * math.cos(direction), st_ * math.sin(direction)
    cy, sy = math.cos(yaw / 2), math.sin(yaw / 2)
    # (cy, 0, 0, sy) (x) (tw, tx, ty, 0)
    return (cy * tw, cy * tx - sy * ty, cy * ty + sy * tx, sy * tw)


@settings(max_examples=25, deadline=None)
@given(
    tilt=st.floats(0.0, math.radians(30.0)),
    direction=st.floats(-math.pi, math.pi),
    yaw=st.floats(-math.pi, math.pi),
    thrust=st.floats(0.05, 1.0),
    dt=st.sampled_from([0.004, 0.01, 0.02, 0.033]),
)
def test_quaternion_stays_unit_and_rotors_in_range(
    tilt: float, direction: float, yaw: float, thrust: float, dt: float
) -> None:
    """|q| = 1 to 1e-12 after every step; rotor speeds within limits; state finite."""
    a = Airframe(P, pos_ned_m=(0.0, 0.0, -1000.0), ground_z_ned_m=None)
    cmd = AttitudeThrustCmd(_tilt_yaw_q(tilt, direction, yaw), thrust)
    for _ in range(round(0.6 / dt)):
        a.step(cmd, dt)
        s = a.state
        assert abs(float(np.linalg.norm(s.q_ned_frd)) - 1.0) < 1e-12
        assert np.all(np.isfinite(s.to_vector()))
        w = s.rotor_speed_rad_s
        assert np.all(w >= P.rotor_speed_min_rad_s - 1e-9) and np.all(
            w <= P.rotor_speed_max_rad_s + 1e-9
        )
