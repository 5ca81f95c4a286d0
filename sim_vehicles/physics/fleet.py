"""Airframes made from vehicle profiles, and many airframes stepped together (pure physics)."""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
from numpy.typing import ArrayLike

from sim_vehicles.physics.airframe import Airframe, finite_vec3
from sim_vehicles.physics.attitude_control import AttitudeThrustCmd, Command
from sim_vehicles.physics.inner_loops import Px4InnerLoop, make_inner_loop
from sim_vehicles.physics.params import VehicleParams
from sim_vehicles.physics.profiles import advertised_hover_thrust, check_params, get_profile


def estimator_seed(start_world_ned_m: ArrayLike) -> int:
    """The seed of a vehicle's estimator error (px4_estimator.TiltBias): its start position in
    the world, north and east in mm."""
    p0 = [int(round(1000.0 * float(c))) for c in np.asarray(start_world_ned_m, dtype=float)[:2]]
    return (p0[0] * 1_000_003 + p0[1]) & 0xFFFFFFFF


def profile_airframe(
    profile: str,
    params: VehicleParams,
    pos_ned_m: ArrayLike = (0.0, 0.0, 0.0),
    yaw_rad: float = 0.0,
    *,
    ground_z_ned_m: float | None = 0.0,
    seed_pos_ned_m: ArrayLike | None = None,
    estimator_tilt_ne_m_s2: tuple[float, float] | None = None,
) -> Airframe:
    """An Airframe of ``params`` flying the inner loop of the profile named ``profile``
    (sim_vehicles.physics.profiles; ``ideal``: exactly ``Airframe(params, ...)``).
    ``estimator_tilt_ne_m_s2``: px4 only, the estimator's constant tilt error in place of the
    profile's draw (px4_estimator.TiltBias.constant_ne_m_s2)."""
    prof = get_profile(profile)
    check_params(profile, params)
    if prof.gains is None:
        return Airframe(params, pos_ned_m, yaw_rad, ground_z_ned_m=ground_z_ned_m)
    # Each vehicle's estimator error from its own seed: its start position in the world in mm
    # (``seed_pos_ned_m``, else ``pos_ned_m``), so a SIL vehicle in its own local frame draws
    # the error its offline twin draws.
    seed = estimator_seed(pos_ned_m if seed_pos_ned_m is None else seed_pos_ned_m)
    loop = make_inner_loop(prof.gains, advertised_hover_thrust(prof.gains, params), seed)
    if estimator_tilt_ne_m_s2 is not None:
        if not isinstance(loop, Px4InnerLoop):
            raise ValueError(f"estimator_tilt_ne_m_s2: only the px4 profile has it, not {profile}")
        loop.tilt_bias.constant_ne_m_s2 = estimator_tilt_ne_m_s2
    return Airframe(
        params,
        pos_ned_m,
        yaw_rad,
        ground_z_ned_m=ground_z_ned_m,
        inner_loop=loop,
        angular_damping_n_m_s=prof.angular_damping_n_m_s,
    )


MIN_BATCH = 40
"""Fewer vehicles than this (with one params) are stepped one by one: numpy's per-call cost
outweighs the loop it saves (measured break-even ~35 vehicles: ~27 us per vehicle-step at 100
vehicles against ~70 us one by one, but ~340 us at 8)."""


def step_many(
    airframes: Sequence[Airframe],
    cmds: Sequence[Command],
    dt_s: float,
    forces_dist_ned_n: Sequence[ArrayLike],
) -> None:
    """``airframes[i].step(cmds[i], dt_s, forces_dist_ned_n[i])`` for every i, bitwise equal.

    Vehicles that share one ``VehicleParams`` and fly an attitude command are stepped together:
    each substep's attitude law, mixer, motor lag and RK4 run on arrays over the vehicles, with
    the scalar kernels' operations in the same order (ground contact handled per lane).
    """
    if not (len(airframes) == len(cmds) == len(forces_dist_ned_n)):
        raise ValueError("step_many: airframes, cmds and forces must have the same length")
    if not (math.isfinite(dt_s) and dt_s >= 0.0):
        raise ValueError(f"dt_s: must be finite and >= 0, got {dt_s!r}")
    groups: dict[VehicleParams, list[tuple[int, AttitudeThrustCmd]]] = {}
    for i, (a, c) in enumerate(zip(airframes, cmds, strict=True)):
        if isinstance(c, AttitudeThrustCmd) and dt_s > 0.0 and a.inner_loop is None:
            groups.setdefault(a.params, []).append((i, c))
    batched: set[int] = set()
    for members in groups.values():
        if len(members) >= MIN_BATCH:
            idx = [i for i, _ in members]
            forces = [finite_vec3("force_dist_ned_n", forces_dist_ned_n[i]) for i in idx]
            Airframe.step_group([airframes[i] for i in idx], [c for _, c in members], dt_s, forces)
            batched.update(idx)
    for i, a in enumerate(airframes):
        if i not in batched:
            a.step(cmds[i], dt_s, forces_dist_ned_n[i])
