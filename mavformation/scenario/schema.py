"""Frozen dataclasses of a scenario: what ``mavformation.scenario.load`` loads a TOML file into.

Every ``__post_init__`` raises ``ValueError("<key path>: <rule broken>")`` where the key path is
written in the scenario file's own vocabulary (field names are TOML keys, list indices 0-based),
so the loader only has to prefix the table it was building. ``Scenario.__post_init__`` checks what
spans tables: ids named in slots, collision rules and disturbances, and starting separations.
Format and rules: ``docs/scenarios.md``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from typing import Literal

from mavformation.core.legs import Leg, check_legs
from mavformation.core.params import CollisionRule, Formation, MpcConfig
from mavformation.scenario.vehicle_keys import DEFAULT_PROFILE, ProfileName, VehicleParamValues

Triple = tuple[float, float, float]
DisturbanceKind = Literal["step", "ramp", "gust"]
DISTURBANCE_KINDS: tuple[DisturbanceKind, ...] = ("step", "ramp", "gust")
StartMode = Literal["air", "ground"]
START_MODES: tuple[StartMode, ...] = ("air", "ground")
# A vehicle id names a vehicle in the swarm (the neighbour payload carries it in 16 bits,
# adapters/zenoh/wire.py). Over MAVLink it is also the vehicle's system id, 1..254 (255 is by
# convention a ground station): load.require_mavlink_ids refuses the rest there; offline runs
# take any id up to MAX_VEHICLE_ID.
MAX_VEHICLE_ID = 0xFFFF
MAX_MAVLINK_SYSID = 254


def _triple(name: str, value: tuple[float, ...]) -> None:
    if len(value) != 3:
        raise ValueError(f"{name}: must have 3 components (x, y, z), got {len(value)}")
    if not all(math.isfinite(v) for v in value):
        raise ValueError(f"{name}: every component must be finite, got {value!r}")


def _vehicle_id(name: str, value: int) -> None:
    if not 1 <= value <= MAX_VEHICLE_ID:
        raise ValueError(f"{name}: must be in [1, {MAX_VEHICLE_ID}], got {value}")


@dataclass(frozen=True)
class DisturbanceSpec:
    """A force at the plant input of one vehicle, in the scenario's ENU world frame [N].

    Active on ``start_s <= t < end_s``. ``step``: constant ``force_enu_n``; ``ramp``: linear from 0
    at ``start_s`` to ``force_enu_n`` at ``start_s + ramp_s``, then held; ``gust``:
    ``force_enu_n * sin(2 pi frequency_hz (t - start_s))`` (``force_enu_n`` is the amplitude).
    """

    vehicle_id: int
    kind: DisturbanceKind
    force_enu_n: Triple
    start_s: float
    end_s: float = math.inf  # inf: never ends
    ramp_s: float | None = None  # rise time [s], required for (and only for) kind "ramp"
    frequency_hz: float | None = None  # required for (and only for) kind "gust"

    def __post_init__(self) -> None:
        _vehicle_id("vehicle_id", self.vehicle_id)
        if self.kind not in DISTURBANCE_KINDS:
            raise ValueError(f"kind: must be one of {DISTURBANCE_KINDS}, got {self.kind!r}")
        _triple("force_enu_n", self.force_enu_n)
        if not (math.isfinite(self.start_s) and self.start_s >= 0.0):
            raise ValueError(f"start_s: must be finite and >= 0 s, got {self.start_s!r}")
        if math.isnan(self.end_s) or not self.end_s > self.start_s:
            raise ValueError(f"end_s: must be > start_s ({self.start_s!r} s), got {self.end_s!r}")
        for name, kind in (("ramp_s", "ramp"), ("frequency_hz", "gust")):
            value: float | None = getattr(self, name)
            if self.kind == kind:
                if value is None:
                    raise ValueError(f"{name}: required for kind = {kind!r}")
                if not (math.isfinite(value) and value > 0.0):
                    raise ValueError(f"{name}: must be finite and > 0, got {value!r}")
            elif value is not None:
                raise ValueError(f"{name}: only allowed for kind = {kind!r}, not {self.kind!r}")


@dataclass(frozen=True)
class VehicleSpec:
    """One vehicle: its id (also its MAVLink system id), start, plant parameters, constraints.

    ``params`` holds the plant parameters the file sets ([vehicle_defaults] merged with the
    vehicle's own); the simulated plant is the profile's airframe with them over it
    (``mavformation.scenario.airframes.vehicle_params``)."""

    vehicle_id: int
    start_enu_m: Triple  # initial position in the world ENU frame [m]
    params: VehicleParamValues = field(default_factory=VehicleParamValues)
    collision: tuple[CollisionRule, ...] = ()  # this vehicle's rules against its neighbours
    profile: ProfileName = DEFAULT_PROFILE  # inner loop + airframe (sim_vehicles profiles)

    def __post_init__(self) -> None:
        _vehicle_id("vehicle_id", self.vehicle_id)
        _triple("start_enu_m", self.start_enu_m)
        seen: dict[int, int] = {}
        for j, rule in enumerate(self.collision):
            key = f"collision[{j}].neighbour_id"
            if rule.neighbour_id == self.vehicle_id:
                raise ValueError(
                    f"{key}: a vehicle cannot have a collision rule against itself "
                    f"(vehicle {self.vehicle_id})"
                )
            if rule.neighbour_id in seen:
                raise ValueError(
                    f"{key}: duplicate rule against neighbour {rule.neighbour_id} "
                    f"(also collision[{seen[rule.neighbour_id]}])"
                )
            seen[rule.neighbour_id] = j


@dataclass(frozen=True)
class WorldReference:
    """Geodetic origin of the shared ENU world frame (default: ITA, Sao Jose dos Campos).

    ``from_vehicle``: derive it instead from that vehicle's origin and start (``world =
    "from_vehicle"`` names the lowest id; docs/frames.md); lat/lon/alt are then not given."""

    lat_deg: float = -23.2108  # WGS-84 latitude [deg], in [-90, 90]
    lon_deg: float = -45.8761  # WGS-84 longitude [deg], in [-180, 180]
    alt_m: float = 600.0  # altitude above mean sea level [m]
    from_vehicle: int | None = None  # the vehicle whose origin and start give the world

    def __post_init__(self) -> None:
        if self.from_vehicle is not None:
            _vehicle_id("from_vehicle", self.from_vehicle)
        for name, lim in (("lat_deg", 90.0), ("lon_deg", 180.0)):
            v = getattr(self, name)
            if not (math.isfinite(v) and -lim <= v <= lim):
                raise ValueError(f"{name}: must be in [-{lim:g}, {lim:g}] deg, got {v!r}")
        if not math.isfinite(self.alt_m):
            raise ValueError(f"alt_m: must be finite, got {self.alt_m!r}")


@dataclass(frozen=True)
class Scenario:
    """A whole validated scenario file."""

    name: str
    source: str  # where it was loaded from (file path), for messages
    duration_s: float  # simulated flight time [s], > 0
    settle_time_s: float  # max_tracking_error is computed after this [s], in [0, duration_s)
    formation: Formation
    vehicles: tuple[VehicleSpec, ...]
    start: StartMode = "air"  # "air": hovering at start_enu_m; "ground": landed there
    controller: MpcConfig = field(default_factory=MpcConfig)
    disturbances: tuple[DisturbanceSpec, ...] = ()
    world: WorldReference = field(default_factory=WorldReference)
    protection_radius_m: float = 0.3  # l of Fig 4 [m]; starts closer than 2 l are refused
    description: str = ""
    overrides: tuple[str, ...] = ()  # --set KEY=VALUE items applied over the file
    # [[legs]]: slot sets flown in sequence (core/legs.py); formation.slots is then leg 0's.
    legs: tuple[Leg, ...] = ()

    def __post_init__(self) -> None:
        if not self.name.strip():
            raise ValueError("name: must not be empty")
        if not (math.isfinite(self.duration_s) and self.duration_s > 0.0):
            raise ValueError(f"duration_s: must be finite and > 0 s, got {self.duration_s!r}")
        if not (math.isfinite(self.settle_time_s) and 0.0 <= self.settle_time_s < self.duration_s):
            raise ValueError(
                f"settle_time_s: must be in [0, duration_s) = [0, {self.duration_s!r}) s, "
                f"got {self.settle_time_s!r}"
            )
        if self.start not in START_MODES:
            raise ValueError(f"start: must be one of {START_MODES}, got {self.start!r}")
        l_m = self.protection_radius_m
        if not (math.isfinite(l_m) and l_m > 0.0):
            raise ValueError(f"protection_radius_m: must be finite and > 0 m, got {l_m!r}")
        if not self.vehicles:
            raise ValueError("vehicles: at least one [[vehicles]] entry is required")
        index = self._check_vehicles()
        if self.legs:
            self._take_leg_slots(index)
        self._check_slots(index)
        if self.world.from_vehicle is not None and self.world.from_vehicle not in index:
            raise ValueError(f"world.from_vehicle: {_unknown(self.world.from_vehicle, index)}")
        for k, d in enumerate(self.disturbances):
            key = f"disturbances[{k}]"
            if d.vehicle_id not in index:
                raise ValueError(f"{key}.vehicle_id: {_unknown(d.vehicle_id, index)}")
            if d.start_s >= self.duration_s:
                raise ValueError(
                    f"{key}.start_s: must be < duration_s ({self.duration_s!r} s), "
                    f"got {d.start_s!r}"
                )

    def _check_vehicles(self) -> dict[int, int]:
        """Ids, neighbours, safety distances, starts; returns vehicle id -> index."""
        index: dict[int, int] = {}
        for i, v in enumerate(self.vehicles):
            if v.vehicle_id in index:
                raise ValueError(
                    f"vehicles[{i}].vehicle_id: duplicate vehicle id {v.vehicle_id} "
                    f"(also vehicles[{index[v.vehicle_id]}])"
                )
            index[v.vehicle_id] = i
        two_l = 2.0 * self.protection_radius_m
        lo, hi = self.controller.r_min_enu_m, self.controller.r_max_enu_m
        for i, v in enumerate(self.vehicles):
            for j, rule in enumerate(v.collision):
                key = f"vehicles[{i}].collision[{j}]"
                if rule.neighbour_id not in index:
                    raise ValueError(f"{key}.neighbour_id: {_unknown(rule.neighbour_id, index)}")
                if any(0.0 < d < two_l for d in rule.d_m):
                    raise ValueError(
                        f"{key}.d_m: each component must be 0 (axis not constrained) or "
                        f">= 2 * protection_radius_m = {two_l:g} m, got {list(rule.d_m)}"
                    )
                self._check_start_clear(i, j)
            if not all(lo[a] <= v.start_enu_m[a] <= hi[a] for a in range(3)):
                raise ValueError(
                    f"vehicles[{i}].start_enu_m: {list(v.start_enu_m)} is outside the position box "
                    f"controller.r_min_enu_m..r_max_enu_m = {list(lo)}..{list(hi)}"
                )
            for k in range(i):
                w = self.vehicles[k]
                dist = math.dist(v.start_enu_m, w.start_enu_m)
                if dist < two_l:
                    raise ValueError(
                        f"vehicles[{i}].start_enu_m: vehicles {w.vehicle_id} and {v.vehicle_id} "
                        f"start {dist:.3f} m apart, inside each other's protection spheres "
                        f"(must be >= 2 * protection_radius_m = {two_l:g} m)"
                    )
        return index

    def _check_start_clear(self, i: int, j: int) -> None:
        """A rule active from t <= 0 must hold at the starting positions (else its side is moot)."""
        v = self.vehicles[i]
        rule = v.collision[j]
        if not rule.enabled or rule.active_from_s > 0.0:
            return
        other = self.vehicle(rule.neighbour_id)
        if self.controller.separation_rule == "halfspace":
            # The ellipsoid |E (r_i - r_j)| >= 1, E = diag(1/d_a) over the axes with d_a > 0.
            scaled = [
                (v.start_enu_m[a] - other.start_enu_m[a]) / rule.d_m[a]
                for a in range(3)
                if rule.d_m[a] > 0.0
            ]
            if not scaled or math.hypot(*scaled) >= 1.0:
                return
            raise ValueError(
                f"vehicles[{i}].collision[{j}].active_from_s: vehicles {v.vehicle_id} and "
                f"{other.vehicle_id} start inside each other's separation ellipsoid (d_m), so "
                "the rule would be broken from t = 0; set active_from_s > 0 or move the starts"
            )
        if self.controller.collision_axes == "dominant":
            # Only the axis with the most margin is constrained: one clear axis is enough.
            gaps = [
                abs(v.start_enu_m[a] - other.start_enu_m[a]) / rule.d_m[a]
                for a in range(3)
                if rule.d_m[a] > 0.0
            ]
            if not gaps or max(gaps) >= 1.0:
                return
            raise ValueError(
                f"vehicles[{i}].collision[{j}].active_from_s: vehicles {v.vehicle_id} and "
                f"{other.vehicle_id} start closer than d_m on every constrained axis, so the "
                "rule would be broken from t = 0; set active_from_s > 0 or move the starts"
            )
        for a, name in enumerate("xyz"):
            gap = abs(v.start_enu_m[a] - other.start_enu_m[a])
            if rule.d_m[a] > 0.0 and gap < rule.d_m[a]:
                raise ValueError(
                    f"vehicles[{i}].collision[{j}].active_from_s: vehicles {v.vehicle_id} and "
                    f"{other.vehicle_id} start {gap:.3f} m apart along {name}, inside "
                    f"d_m[{a}] = {rule.d_m[a]:g} m, so the rule would be broken from t = 0; "
                    "set active_from_s > 0 (after the formation has formed) or move the starts"
                )

    def _take_leg_slots(self, index: dict[int, int]) -> None:
        """With [[legs]] the slots are the legs': formation.slots becomes leg 0's."""
        if self.formation.slots and self.formation.slots != self.legs[0].slots:
            raise ValueError(
                "formation.slots: give the slots in [[legs]] when the scenario has legs "
                "(formation.slots is then the first leg's)"
            )
        check_legs(self.legs, index, self.duration_s)
        formation = replace(self.formation, slots=self.legs[0].slots)
        object.__setattr__(self, "formation", formation)

    def _check_slots(self, index: dict[int, int]) -> None:
        slotted = set()
        for s, slot in enumerate(self.formation.slots):
            if slot.vehicle_id not in index:
                raise ValueError(
                    f"formation.slots[{s}].vehicle_id: {_unknown(slot.vehicle_id, index)}"
                )
            slotted.add(slot.vehicle_id)
        for i, v in enumerate(self.vehicles):
            if v.vehicle_id not in slotted:
                raise ValueError(
                    f"vehicles[{i}].vehicle_id: vehicle {v.vehicle_id} has no formation slot "
                    "(add a [[formation.slots]] entry for it)"
                )

    def vehicle(self, vehicle_id: int) -> VehicleSpec:
        """The vehicle with this id (KeyError if none)."""
        for v in self.vehicles:
            if v.vehicle_id == vehicle_id:
                return v
        raise KeyError(vehicle_id)


def _unknown(vehicle_id: int, index: dict[int, int]) -> str:
    known = ", ".join(str(i) for i in index)
    return f"names unknown vehicle {vehicle_id} (vehicles are: {known})"
