"""Flat-earth conversion between local NED offsets and WGS84 lat/lon/alt (pure).

Adequate for the few hundred metres a swarm flies: error ~ (d / R)^2, centimetres at 1 km.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

EARTH_RADIUS_M = 6_371_000.0


@dataclass(frozen=True)
class GeoPoint:
    """Latitude/longitude [deg] and altitude AMSL [m]."""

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


def offset(ref: GeoPoint, north_m: float, east_m: float, down_m: float) -> GeoPoint:
    """The point ``(north, east, down)`` metres from ``ref``."""
    lat = ref.lat_deg + math.degrees(north_m / EARTH_RADIUS_M)
    lon = ref.lon_deg + math.degrees(
        east_m / (EARTH_RADIUS_M * math.cos(math.radians(ref.lat_deg)))
    )
    return GeoPoint(lat, lon, ref.alt_m - down_m)


def to_lat_lon_alt(origin: GeoPoint, pos_ned_m: tuple[float, float, float]) -> GeoPoint:
    """Global position of a local NED position relative to ``origin``."""
    return offset(origin, pos_ned_m[0], pos_ned_m[1], pos_ned_m[2])
