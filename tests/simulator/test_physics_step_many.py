"""step_many: the vectorised step of many airframes equals stepping them one by one, bitwise."""

from __future__ import annotations

import math

import numpy as np
import pytest

from sim_vehicles.physics.airframe import Airframe
from sim_vehicles.physics.attitude_control import AttitudeThrustCmd, Command, RatesThrustCmd
from sim_vehicles.physics.fleet import MIN_BATCH, step_many
from sim_vehicles.physics.params import VehicleParams


def _unit(v: np.ndarray) -> tuple[float, float, float, float]:
    q = v / np.linalg.norm(v)
    return (float(q[0]), float(q[1]), float(q[2]), float(q[3]))


def _fleet(p: VehicleParams, rng: np.random.Generator, n: int) -> list[Airframe]:
    out = []
    for i in range(n):
        if i % 4 == 0:  # on the ground
            out.append(Airframe(p, (rng.normal(), rng.normal(), 0.0)))
        elif i % 4 == 1:  # just above it, falling
            out.append(Airframe(p, (0.0, 0.0, -0.02), vel_ned_m_s=(0.0, 0.0, 1.0)))
        else:
            pos = (rng.normal(), rng.normal(), -2.0 - rng.random())
            out.append(Airframe(p, pos, yaw_rad=rng.uniform(-3, 3), ground_z_ned_m=None))
    return out


@pytest.mark.parametrize("dt_s", [0.02, 0.015])
def test_step_many_equals_the_loop_bitwise(dt_s: float) -> None:
    """Attitude commands with large tilts (mixer saturation), full and zero thrust, ground
    contact and lift-off, a shortened last substep, and rate commands among them."""
    p = VehicleParams()
    rng = np.random.default_rng(3)
    n = 3 * MIN_BATCH
    batch, loop = _fleet(p, np.random.default_rng(1), n), _fleet(p, np.random.default_rng(1), n)
    for step in range(60):
        cmds: list[Command] = []
        for i in range(n):
            if i == 5 and step % 3 == 0:
                cmds.append(RatesThrustCmd((0.1, -0.2, 0.3), 0.6))
                continue
            tilt = 0.05 if step < 20 else 0.8
            q = np.array([1.0, *(tilt * rng.normal(size=3))])
            thrust = float(rng.choice([0.0, 1.0, rng.random(), p.hover_thrust_norm * 1.05]))
            cmds.append(AttitudeThrustCmd(_unit(q), thrust))
        forces = [tuple(rng.normal(scale=0.5, size=3)) for _ in range(n)]
        step_many(batch, cmds, dt_s, forces)
        for a, c, f in zip(loop, cmds, forces, strict=True):
            a.step(c, dt_s, f)
        for a, b in zip(batch, loop, strict=True):
            assert a._s == b._s and a._w == b._w
            assert a.on_ground == b.on_ground and a.t_s == b.t_s
            assert np.array_equal(a.accel_ned_m_s2, b.accel_ned_m_s2)
    assert any(a.on_ground for a in loop) and not all(a.on_ground for a in loop)
    assert all(math.isfinite(v) for a in batch for v in a._s)


def test_step_many_rejects_mismatched_lengths() -> None:
    a = Airframe(VehicleParams(), (0.0, 0.0, -1.0))
    with pytest.raises(ValueError, match="same length"):
        step_many([a], [], 0.02, [(0.0, 0.0, 0.0)])
