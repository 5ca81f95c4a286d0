"""Vehicle spec file (``sim-vehicles --spec FILE.json``), format v1: every vehicle of a run.

Parsed strictly: every key is checked (unknown keys, missing required keys, wrong types, bad
values), each error a ``SpecError`` reading ``"<file>: <key path>: <rule>"``. Format: the
"Vehicle spec file" section of docs/mavlink.md. Pure: no sockets; imports nothing from
mavformation.
"""

from __future__ import annotations

import dataclasses
import json
import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Any

from mavlink_common.geo import GeoPoint
from sim_vehicles.physics.disturbance import Disturbance, GustForce, RampForce, StepForce
from sim_vehicles.physics.params import VehicleParams
from sim_vehicles.physics.profiles import DEFAULT_PROFILE, PROFILE_NAMES, check_params, get_profile

SPEC_VERSION = 1
Vec3 = tuple[float, float, float]

_TOP_KEYS = {"version": True, "world": True, "mission_start_s": False, "vehicles": True}
_WORLD_KEYS = {"lat_deg": True, "lon_deg": True, "alt_m": True}
_VEHICLE_KEYS = {
    "sysid": True,
    "instance": False,
    "start_ned_m": True,
    "yaw_rad": False,
    "profile": False,
    "params": False,
    "disturbances": False,
}
_DIST_KEYS: dict[str, dict[str, bool]] = {
    "step": {"kind": True, "force_ned_n": True, "start_s": True, "end_s": False},
    "ramp": {"kind": True, "force_ned_n": True, "start_s": True, "ramp_s": True, "end_s": False},
    "gust": {
        "kind": True,
        "amplitude_ned_n": True,
        "frequency_hz": True,
        "start_s": True,
        "end_s": False,
        "phase_rad": False,
    },
}
_PARAM_FIELDS = {f.name for f in fields(VehicleParams)}


class SpecError(ValueError):
    """An invalid spec file; the message is ``"<file>: <key path>: <rule>"``."""


@dataclass(frozen=True)
class VehicleSpec:
    """One vehicle of the run."""

    sysid: int
    """MAVLink system id, 1..254, unique in the file."""
    instance: int
    """Port instance i (ports as instance i of ``--count``), unique; default: list index."""
    start_ned_m: Vec3
    """Start relative to the world reference [m, NED], z <= 0."""
    yaw_rad: float
    """Initial NED yaw [rad]."""
    profile: str
    """Inner loop + airframe (sim_vehicles/physics/profiles.py); default: the command line's."""
    params: VehicleParams
    """The profile's airframe overridden by the file's ``params``."""
    disturbances: tuple[Disturbance, ...]
    """Scheduled plant-input forces, times in mission seconds."""


@dataclass(frozen=True)
class RunSpec:
    """A whole validated spec file."""

    source: str
    world: GeoPoint
    mission_start_s: float
    """Vehicle time [s] at which mission time is 0 (disturbance times are mission times)."""
    vehicles: tuple[VehicleSpec, ...]


class _Checker:
    """Typed access to JSON values, raising SpecError with the file name and key path."""

    def __init__(self, source: str) -> None:
        self.source = source

    def fail(self, path: str, rule: str) -> SpecError:
        return SpecError(f"{self.source}: {path}: {rule}")

    def obj(self, value: Any, path: str, keys: Mapping[str, bool]) -> dict[str, Any]:
        """A JSON object with only ``keys`` (name -> required) present."""
        if not isinstance(value, dict):
            raise self.fail(path or "top level", f"must be an object, got {_kind(value)}")
        prefix = f"{path}." if path else ""
        for k in value:
            if k not in keys:
                raise self.fail(f"{prefix}{k}", f"unknown key (allowed: {', '.join(keys)})")
        for k, required in keys.items():
            if required and k not in value:
                raise self.fail(f"{prefix}{k}", "required key missing")
        return value

    def number(self, value: Any, path: str) -> float:
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise self.fail(path, f"must be a number, got {_kind(value)}")
        if not math.isfinite(value):
            raise self.fail(path, f"must be finite, got {value!r}")
        return float(value)

    def integer(self, value: Any, path: str) -> int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise self.fail(path, f"must be an integer, got {_kind(value)}")
        return value

    def vec3(self, value: Any, path: str) -> Vec3:
        if not isinstance(value, list) or len(value) != 3:
            raise self.fail(path, f"must be a list of 3 numbers, got {_kind(value)}")
        x, y, z = (self.number(v, f"{path}[{i}]") for i, v in enumerate(value))
        return (x, y, z)

    def build(self, path: str, make: Callable[[], Any]) -> Any:
        """Call a validating constructor; its ``"field: rule"`` ValueError gets the key path."""
        try:
            return make()
        except ValueError as exc:
            field, sep, rule = str(exc).partition(": ")
            if sep and field.isidentifier():
                raise self.fail(f"{path}.{field}", rule) from None
            raise self.fail(path, str(exc)) from None


def _kind(value: Any) -> str:
    names = {dict: "an object", list: "a list", str: "a string", bool: "a boolean"}
    if value is None:
        return "null"
    for t, name in names.items():
        if isinstance(value, t):
            return f"{name} {json.dumps(value)[:40]}"
    return repr(value)


def _reject_constant(name: str) -> Any:
    hint = " (for an end_s that never comes, omit it or use null)" if "Inf" in name else ""
    raise ValueError(f"{name} is not JSON{hint}")


def _no_duplicates(pairs: list[tuple[str, Any]]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for k, v in pairs:
        if k in out:
            raise ValueError(f"duplicate key {k!r}")
        out[k] = v
    return out


def load_spec(path: str | Path, default_profile: str = DEFAULT_PROFILE) -> RunSpec:
    """Read and validate a spec file (raises SpecError); ``default_profile`` is the profile of
    vehicles without a ``profile`` key."""
    source = str(path)
    try:
        text = Path(path).read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise SpecError(f"{source}: cannot read: {exc}") from None
    try:
        data = json.loads(text, parse_constant=_reject_constant, object_pairs_hook=_no_duplicates)
    except json.JSONDecodeError as exc:
        raise SpecError(
            f"{source}: line {exc.lineno} column {exc.colno}: invalid JSON: {exc.msg}"
        ) from None
    except ValueError as exc:
        raise SpecError(f"{source}: invalid JSON: {exc}") from None
    return parse_spec(data, source, default_profile)


def parse_spec(
    data: Any, source: str = "<spec>", default_profile: str = DEFAULT_PROFILE
) -> RunSpec:
    """Validate already-decoded JSON (raises SpecError)."""
    c = _Checker(source)
    top = c.obj(data, "", _TOP_KEYS)
    version = c.integer(top["version"], "version")
    if version != SPEC_VERSION:
        raise c.fail("version", f"must be {SPEC_VERSION}, got {version}")
    w = c.obj(top["world"], "world", _WORLD_KEYS)
    lat, lon, alt = (c.number(w[k], f"world.{k}") for k in _WORLD_KEYS)
    try:
        world = GeoPoint(lat, lon, alt)
    except ValueError as exc:
        key = "lat_deg" if "latitude" in str(exc) else "lon_deg" if "longitude" in str(exc) else ""
        raise c.fail(f"world.{key}" if key else "world", str(exc)) from None
    mission_start_s = c.number(top.get("mission_start_s", 0.0), "mission_start_s")
    if mission_start_s < 0.0:
        raise c.fail("mission_start_s", f"must be >= 0 s, got {mission_start_s!r}")
    raw = top["vehicles"]
    if not isinstance(raw, list) or not raw:
        raise c.fail("vehicles", f"must be a non-empty list, got {_kind(raw)}")
    vehicles = tuple(
        _vehicle(c, v, f"vehicles[{i}]", i, default_profile) for i, v in enumerate(raw)
    )
    for attr in ("sysid", "instance"):
        seen: dict[int, int] = {}
        for i, v in enumerate(vehicles):
            value = getattr(v, attr)
            if value in seen:
                why = " (a GCS tells vehicles apart only by sysid)" if attr == "sysid" else ""
                raise c.fail(
                    f"vehicles[{i}].{attr}",
                    f"duplicate {attr} {value} (also vehicles[{seen[value]}]){why}",
                )
            seen[value] = i
    return RunSpec(source, world, mission_start_s, vehicles)


def _vehicle(c: _Checker, value: Any, path: str, index: int, default_profile: str) -> VehicleSpec:
    v = c.obj(value, path, _VEHICLE_KEYS)
    sysid = c.integer(v["sysid"], f"{path}.sysid")
    if not 1 <= sysid <= 254:
        raise c.fail(f"{path}.sysid", f"must be in 1..254 (255 is the GCS), got {sysid}")
    instance = c.integer(v.get("instance", index), f"{path}.instance")
    if instance < 0:
        raise c.fail(f"{path}.instance", f"must be >= 0, got {instance}")
    start = c.vec3(v["start_ned_m"], f"{path}.start_ned_m")
    if start[2] > 0.0:
        raise c.fail(f"{path}.start_ned_m", f"z = {start[2]!r} > 0 is below ground (NED)")
    yaw = c.number(v.get("yaw_rad", 0.0), f"{path}.yaw_rad")
    profile = v.get("profile", default_profile)
    if profile not in PROFILE_NAMES:
        raise c.fail(
            f"{path}.profile", f"must be one of {', '.join(PROFILE_NAMES)}, got {_kind(profile)}"
        )
    params = _params(c, v.get("params", {}), f"{path}.params", get_profile(profile).airframe)
    c.build(f"{path}.params", lambda: check_params(profile, params))
    raw = v.get("disturbances", [])
    if not isinstance(raw, list):
        raise c.fail(f"{path}.disturbances", f"must be a list, got {_kind(raw)}")
    dist = tuple(_disturbance(c, d, f"{path}.disturbances[{j}]") for j, d in enumerate(raw))
    return VehicleSpec(sysid, instance, start, yaw, profile, params, dist)


def _params(c: _Checker, value: Any, path: str, base: VehicleParams) -> VehicleParams:
    p = c.obj(value, path, dict.fromkeys(sorted(_PARAM_FIELDS), False))
    kw: dict[str, Any] = {}
    for name, raw in p.items():
        key = f"{path}.{name}"
        if name == "frame":
            if not isinstance(raw, str):
                raise c.fail(key, f"must be a string, got {_kind(raw)}")
            kw[name] = raw
        elif name == "inertia_kg_m2":
            kw[name] = c.vec3(raw, key)
        else:
            kw[name] = c.number(raw, key)
    params: VehicleParams = c.build(path, lambda: dataclasses.replace(base, **kw))
    return params


def _disturbance(c: _Checker, value: Any, path: str) -> Disturbance:
    if not isinstance(value, dict):
        raise c.fail(path, f"must be an object, got {_kind(value)}")
    kind = value.get("kind")
    if kind not in _DIST_KEYS:
        raise c.fail(f"{path}.kind", f"must be one of {sorted(_DIST_KEYS)}, got {_kind(kind)}")
    d = c.obj(value, path, _DIST_KEYS[kind])

    def num(name: str, default: float = math.nan) -> float:
        if name not in d:
            return default  # only optional keys can be absent (checked above)
        if name == "end_s" and d[name] is None:
            return math.inf
        return c.number(d[name], f"{path}.{name}")

    start_s, end_s = num("start_s"), num("end_s", math.inf)
    if kind == "step":
        f = c.vec3(d["force_ned_n"], f"{path}.force_ned_n")
        out: Disturbance = c.build(path, lambda: StepForce(f, start_s, end_s))
    elif kind == "ramp":
        f = c.vec3(d["force_ned_n"], f"{path}.force_ned_n")
        ramp_s = num("ramp_s")
        out = c.build(path, lambda: RampForce(f, start_s, ramp_s, end_s))
    else:
        a = c.vec3(d["amplitude_ned_n"], f"{path}.amplitude_ned_n")
        hz, phase = num("frequency_hz"), num("phase_rad", 0.0)
        out = c.build(path, lambda: GustForce(a, hz, start_s, end_s, phase))
    return out
