"""Flat-earth (local tangent plane) maps between geodetic points and ENU offsets (pure).

A sphere of radius 6371 km, east scaled by the cosine of the *reference* latitude; the simulated
vehicles place themselves with ``offset`` (NED) and the agent reads them back with
:func:`enu_from_geodetic`, its exact inverse. Error against WGS-84 ~ (d / R)^2: centimetres at
1 km, ample for a swarm.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Protocol

import numpy as np
from numpy.typing import NDArray

EARTH_RADIUS_M = 6_371_000.0


class LatLonAlt(Protocol):
    """Anything with WGS-84 latitude/longitude [deg] and altitude AMSL [m] (e.g. the
    scenario's ``WorldReference``)."""

    @property
    def lat_deg(self) -> float: ...

    @property
    def lon_deg(self) -> float: ...

    @property
    def alt_m(self) -> float: ...


@dataclass(frozen=True)
class GeoPoint:
    """Latitude/longitude [deg] and altitude AMSL [m], validated."""

    lat_deg: float
    lon_deg: float
    alt_m: float

    def __post_init__(self) -> None:
        if not (math.isfinite(self.lat_deg) and -89.0 <= self.lat_deg <= 89.0):
            raise ValueError(f"latitude must be in [-89, 89] deg, got {self.lat_deg!r}")
        if not (math.isfinite(self.lon_deg) and -180.0 <= self.lon_deg <= 180.0):
            raise ValueError(f"longitude must be in [-180, 180] deg, got {self.lon_deg!r}")
        if not math.isfinite(self.alt_m):
            raise ValueError(f"altitude must be finite, got {self.alt_m!r}")


def enu_from_geodetic(ref: LatLonAlt, point: LatLonAlt) -> NDArray[np.float64]:
    """(East, North, Up) metres of ``point`` from ``ref``; longitude differences wrap at 180."""
    dlon = (point.lon_deg - ref.lon_deg + 180.0) % 360.0 - 180.0
    north = math.radians(point.lat_deg - ref.lat_deg) * EARTH_RADIUS_M
    east = math.radians(dlon) * EARTH_RADIUS_M * math.cos(math.radians(ref.lat_deg))
    return np.array([east, north, point.alt_m - ref.alt_m])


def geodetic_from_enu(ref: LatLonAlt, east_m: float, north_m: float, up_m: float) -> GeoPoint:
    """The point ``(east, north, up)`` metres from ``ref``; inverse of :func:`enu_from_geodetic`."""
    lat = ref.lat_deg + math.degrees(north_m / EARTH_RADIUS_M)
    lon = ref.lon_deg + math.degrees(
        east_m / (EARTH_RADIUS_M * math.cos(math.radians(ref.lat_deg)))
    )
    lon = (lon + 180.0) % 360.0 - 180.0
    return GeoPoint(lat, lon, ref.alt_m + up_m)


def offset(ref: LatLonAlt, north_m: float, east_m: float, down_m: float) -> GeoPoint:
    """The point ``(north, east, down)`` metres from ``ref`` (the vehicles' NED form)."""
    return geodetic_from_enu(ref, east_m, north_m, -down_m)


def to_lat_lon_alt(origin: LatLonAlt, pos_ned_m: tuple[float, float, float]) -> GeoPoint:
    """Global position of a local NED position relative to ``origin``."""
    return offset(origin, pos_ned_m[0], pos_ned_m[1], pos_ned_m[2])
