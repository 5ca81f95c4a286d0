"""The simulator's side of a scenario's vehicle keys: a vehicle's ``VehicleParams`` are its
profile's airframe with the file's values over it (mavformation.scenario.vehicle_keys).

Used by what simulates (the loader's checks, the offline runner, the launcher's spec); the code
that flies never imports this module.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Mapping
from typing import Any

from mavformation.scenario.convert import Refusal, construct, join_path
from mavformation.scenario.schema import VehicleSpec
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
