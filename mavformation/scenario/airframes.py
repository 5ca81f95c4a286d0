"""The simulator's side of a scenario's vehicle keys: a vehicle's ``VehicleParams`` are its
profile's airframe with the file's values over it (mavformation.scenario.vehicle_keys).

Used by what simulates (the loader's checks, the offline runner, the launcher's spec, the view's
recorder); the code that flies never imports this module. ``to_plant_disturbance``: a scenario
disturbance as the simulated vehicle's force.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Mapping
from typing import Any

from mavformation.core.frames import enu_to_ned
from mavformation.scenario.convert import Refusal, construct, join_path
from mavformation.scenario.schema import DisturbanceSpec, VehicleSpec
from sim_vehicles.physics.disturbance import Disturbance, GustForce, RampForce, StepForce
from sim_vehicles.physics.params import VehicleParams
from sim_vehicles.physics.profiles import check_params, get_profile


def profile_params(
    profile: str,
    given: Mapping[str, Any],
    path: str = "params",
    where: Callable[[str], str] | None = None,
) -> VehicleParams:
    """The airframe of ``profile`` with the ``given`` fields over it, validated; a broken rule is
    ``Refusal(where(field), rule)`` (``where`` defaults to ``path.field``)."""
    at = where or (lambda name: join_path(path, name))
    base = dataclasses.asdict(get_profile(profile).airframe)
    params = construct(VehicleParams, {**base, **given}, path, at)
    try:
        check_params(profile, params)
    except ValueError as err:
        field, _, rule = str(err).partition(": ")
        raise Refusal(at(field), rule) from None
    return params


def vehicle_params(vehicle: VehicleSpec) -> VehicleParams:
    """The ``VehicleParams`` the scenario's ``vehicle`` flies (checked when it was loaded)."""
    return profile_params(vehicle.profile, vehicle.params.given())


def to_plant_disturbance(d: DisturbanceSpec) -> Disturbance:
    """A scenario disturbance (ENU) as the simulated vehicle's (NED) force."""
    f = tuple(float(v) for v in enu_to_ned(d.force_enu_n))
    f3 = (f[0], f[1], f[2])
    if d.kind == "step":
        return StepForce(f3, d.start_s, d.end_s)
    if d.kind == "ramp":
        assert d.ramp_s is not None
        return RampForce(f3, d.start_s, d.ramp_s, d.end_s)
    assert d.frequency_hz is not None
    return GustForce(f3, d.frequency_hz, d.start_s, d.end_s)
