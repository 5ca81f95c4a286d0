"""``world = "from_vehicle"``: the scenario's world frame derived from one vehicle (docs/frames.md).

The reference vehicle (the scenario's ``[world] from_vehicle``, or its lowest id) booted on the
ground below its start position, as PX4, ArduPilot and sim-vehicles place their local origin
(the EKF origin where they booted). The world is therefore its origin moved back by its start's
east and north, at the origin's altitude (the ground):

    world = origin - (start_e, start_n, 0)   so that   enu(world -> origin) = (start_e, start_n, 0)

Its agent derives it once connected and publishes a ``WorldVote`` every ``VOTE_PERIOD_S`` on
``mavformation/<swarm>/vehicles/<id>/world`` (JSON ``{"v": id, "ref": reference id, "w": [lat,
lon, alt] or null, "r": refusal or null}``, at most 512 bytes). Every other agent adopts the
reference's world and votes it too. An agent refuses (``Refused``) when another names another
reference vehicle, flies another world, refuses, or when no world came within ``wait_s``.

Pure logic: no I/O; the mission (mavformation/agent/mission.py) carries the votes.
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping
from dataclasses import dataclass

from mavformation.agent.mission_clock import Lla, Refused, describe_lla, same_lla
from mavlink_common.geo import EARTH_RADIUS_M, GeoPoint, LatLonAlt

VOTE_PERIOD_S = 0.2  # re-published this often: an agent that starts late still hears it
MAX_VOTE_BYTES = 512


class WorldVoteError(ValueError):
    """A payload that is not a world vote (dropped by the bus)."""


@dataclass(frozen=True)
class WorldVote:
    vehicle_id: int
    reference_id: int  # the vehicle this agent derives the world from
    world: GeoPoint | None  # the world this agent flies (None: not known yet)
    refused: str | None = None  # this agent will not fly: why

    def encode(self) -> bytes:
        w = self.world
        lla = None if w is None else [w.lat_deg, w.lon_deg, w.alt_m]
        return json.dumps(
            {"v": self.vehicle_id, "ref": self.reference_id, "w": lla, "r": self.refused}
        ).encode()

    @classmethod
    def decode(cls, payload: bytes) -> WorldVote:
        if len(payload) > MAX_VOTE_BYTES:
            raise WorldVoteError(f"vote of {len(payload)} bytes > {MAX_VOTE_BYTES}")
        try:
            d = json.loads(payload)
            vid, ref, w, r = d["v"], d["ref"], d["w"], d["r"]
        except (ValueError, KeyError, TypeError) as exc:
            raise WorldVoteError(f"not a world vote: {exc}") from exc
        for name, i in (("vehicle id", vid), ("reference id", ref)):
            if not (isinstance(i, int) and not isinstance(i, bool) and 1 <= i <= 255):
                raise WorldVoteError(f"{name} {i!r}")
        if r is not None and not isinstance(r, str):
            raise WorldVoteError(f"refusal {r!r} is not text")
        if w is None:
            return cls(vid, ref, None, r)
        if not (isinstance(w, list) and len(w) == 3 and all(_number(x) for x in w)):
            raise WorldVoteError(f"world {w!r} is not [lat, lon, alt]")
        try:
            world = GeoPoint(float(w[0]), float(w[1]), float(w[2]))
        except ValueError as exc:
            raise WorldVoteError(f"world {w!r}: {exc}") from exc
        return cls(vid, ref, world, r)


def _number(x: object) -> bool:
    return isinstance(x, int | float) and not isinstance(x, bool) and math.isfinite(x)


def world_from_origin(origin: LatLonAlt, start_enu_m: tuple[float, float, float]) -> GeoPoint:
    """The world whose ENU frame puts ``origin`` at (start_e, start_n, 0): exactly, in the
    equirectangular map of mavlink_common.geo (east scaled by cos of the world's latitude)."""
    east_m, north_m = start_enu_m[0], start_enu_m[1]
    lat = origin.lat_deg - math.degrees(north_m / EARTH_RADIUS_M)
    lon = origin.lon_deg - math.degrees(east_m / (EARTH_RADIUS_M * math.cos(math.radians(lat))))
    return GeoPoint(lat, (lon + 180.0) % 360.0 - 180.0, origin.alt_m)


def lla(w: LatLonAlt) -> Lla:
    return (w.lat_deg, w.lon_deg, w.alt_m)


def same_world(a: LatLonAlt, b: LatLonAlt) -> bool:
    return same_lla(lla(a), lla(b))


def describe(w: LatLonAlt) -> str:
    return describe_lla(lla(w))


@dataclass(frozen=True)
class WorldConfig:
    own_id: int
    reference_id: int
    group_ids: tuple[int, ...]  # every vehicle of the scenario, own included
    wait_s: float = 30.0  # longest wait for the reference's world

    def __post_init__(self) -> None:
        for name in ("own_id", "reference_id"):
            if getattr(self, name) not in self.group_ids:
                raise ValueError(
                    f"{name}: vehicle {getattr(self, name)} is not in {self.group_ids}"
                )
        if not (math.isfinite(self.wait_s) and self.wait_s > 0.0):
            raise ValueError(f"wait_s: must be finite and > 0 s, got {self.wait_s!r}")


class WorldAgreement:
    """One agent's side: the reference ``derive``s, the others adopt; ``step`` checks every vote."""

    def __init__(self, cfg: WorldConfig, now_s: float) -> None:
        self.cfg = cfg
        self.world: GeoPoint | None = None
        self.echoed = False  # the last refusal was another agent's
        self._deadline_s = now_s + cfg.wait_s

    @property
    def is_reference(self) -> bool:
        return self.cfg.own_id == self.cfg.reference_id

    def derive(self, origin: LatLonAlt, start_enu_m: tuple[float, float, float]) -> GeoPoint:
        self.world = world_from_origin(origin, start_enu_m)
        return self.world

    def vote(self, refused: str | None = None) -> WorldVote:
        return WorldVote(self.cfg.own_id, self.cfg.reference_id, self.world, refused)

    def step(self, now_s: float, votes: Mapping[int, WorldVote]) -> GeoPoint | Refused | None:
        """``votes``: the other agents' latest. A world once adopted (the first time: the
        caller maps the link with it), a refusal, or nothing new."""
        c = self.cfg
        for vid in sorted(votes):
            v = votes[vid]
            if vid == c.own_id or vid not in c.group_ids:
                continue
            if v.refused is not None:
                self.echoed = True  # a refusal of another's: not re-published
                return Refused(f"vehicle {vid} refused: {v.refused}")
            if v.reference_id != c.reference_id:
                return Refused(
                    f"vehicle {vid}'s agent derives the world from vehicle {v.reference_id}, "
                    f'this one from vehicle {c.reference_id} (world = "from_vehicle"): their '
                    "scenarios differ"
                )
            if (
                v.world is not None
                and self.world is not None
                and not same_world(v.world, self.world)
            ):
                return Refused(
                    f"vehicle {vid} flies the world {describe(v.world)}, this agent "
                    f"{describe(self.world)} (both from vehicle {c.reference_id})"
                )
        if self.world is None:
            ref = votes.get(c.reference_id)
            if ref is not None and ref.world is not None:
                self.world = ref.world
                return ref.world
            if now_s >= self._deadline_s:
                return Refused(
                    f"no world from vehicle {c.reference_id} within {c.wait_s:g} s "
                    '(world = "from_vehicle"): its agent is not running or not heard, or its '
                    "vehicle has no origin yet"
                )
        return None

    def wake_at_s(self, now_s: float) -> float:
        t = now_s + VOTE_PERIOD_S
        return t if self.world is not None else min(t, self._deadline_s)


__all__ = [
    "VOTE_PERIOD_S",
    "WorldAgreement",
    "WorldConfig",
    "WorldVote",
    "WorldVoteError",
    "describe",
    "lla",
    "same_world",
    "world_from_origin",
]
