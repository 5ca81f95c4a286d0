"""Scenario files: TOML -> frozen, validated dataclasses. The only place TOML is read.

A TOML key is a dataclass field name; every table is checked for unknown and missing keys and
every value for its type before the dataclass validates the rest. All errors are ``ConfigError``
with the message ``"<file>: <key path>: <rule broken>"``, e.g.
``"fig9b.toml: vehicles[1].collision[0].d_m: every component must be >= 0, got (0.0, -1.0, 0.0)"``.
Format: ``docs/scenarios.md``.
"""

from __future__ import annotations

import dataclasses
import re
import tomllib
from collections.abc import Sequence
from pathlib import Path
from typing import Any, TypeVar

import tomli_w

from mavformation.core.inner_loop import INNER_LOOP_PRESETS
from mavformation.core.params import MpcConfig
from mavformation.scenario.convert import (
    Refusal,
    build,
    check_keys,
    convert,
    convert_fields,
    float_value,
    join_path,
    kind_name,
    show_value,
)
from mavformation.scenario.schema import (
    MAX_MAVLINK_SYSID,
    MAX_VEHICLE_ID,
    DisturbanceSpec,
    Scenario,
    VehicleSpec,
    WorldReference,
)
from mavformation.scenario.vehicle_keys import DEFAULT_PROFILE, ProfileName, VehicleParamValues

__all__ = [
    "ConfigError",
    "DisturbanceSpec",
    "Scenario",
    "VehicleSpec",
    "WorldReference",
    "load_scenario",
    "loads_scenario",
]

_VEHICLE_DEFAULTS = "vehicle_defaults"  # the one top-level key that is not a Scenario field
_PROFILE = "profile"  # in [vehicle_defaults] (every vehicle's) and in [[vehicles]] (its own)
_NOT_IN_FILE = frozenset({"source", "overrides"})  # Scenario fields the loader fills in itself
_INNER_LOOP = "inner_loop"  # the one [controller] key that is not an MpcConfig field
_FROM_VEHICLE = "from_vehicle"  # world = "from_vehicle" (docs/frames.md)

T = TypeVar("T")


class ConfigError(ValueError):
    """A scenario file broke a rule; ``str(err)`` is ``"<file>: <key path>: <rule>"``."""

    def __init__(self, source: str, key: str, rule: str) -> None:
        super().__init__(f"{source}: {key}: {rule}")
        self.source = source
        self.key = key
        self.rule = rule


def require_mavlink_ids(scenario: Scenario) -> None:
    """Refuse a scenario whose vehicle ids cannot be MAVLink system ids (1..254): over MAVLink
    (the SIL swarm, an agent on an autopilot) a vehicle id is its system id. Offline runs take
    ids up to 65535 (a 1000-vehicle swarm)."""
    for i, v in enumerate(scenario.vehicles):
        if v.vehicle_id > MAX_MAVLINK_SYSID:
            raise ConfigError(
                scenario.source,
                f"vehicles[{i}].vehicle_id",
                f"must be in [1, {MAX_MAVLINK_SYSID}] to fly over MAVLink (it is the vehicle's "
                f"MAVLink system id; offline runs take ids up to {MAX_VEHICLE_ID}), "
                f"got {v.vehicle_id}",
            )


def profile_overrides(name: str) -> tuple[str, ...]:
    """``--profile NAME``: every vehicle flies the ``NAME`` vehicle profile (sim_vehicles) and the
    MPC models its inner loop with the preset of the same name, the preset's weights winning over
    the file's (the paper files spell out the paper's rho, which does not suit a lagged loop:
    docs/mpc.md). Returned as ``--set`` items, so the run's scenario.toml shows them."""
    if name not in INNER_LOOP_PRESETS:
        raise ConfigError(
            "--profile", "<option>", f"must be one of {', '.join(INNER_LOOP_PRESETS)}, got {name!r}"
        )
    p = INNER_LOOP_PRESETS[name]
    return (
        f'vehicle_defaults.profile="{name}"',
        f'controller.inner_loop="{name}"',
        f"controller.rho={p.rho!r}",
        f"controller.delta_u_max_m_s2={p.delta_u_max_m_s2!r}",
    )


def load_scenario(
    path: str | Path, overrides: Sequence[str] = (), *, airframes: bool = True
) -> Scenario:
    """Read and validate the scenario file at ``path``, with ``--set KEY=VALUE`` overrides.

    ``airframes``: also check every vehicle's plant parameters against the simulator's profile
    (sim_vehicles). The agent, which flies whatever vehicle it is connected to, loads with
    ``airframes=False`` and so never imports the simulator."""
    source = str(path)
    try:
        text = Path(path).read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as err:
        raise ConfigError(source, "<file>", f"cannot read: {err}") from None
    return loads_scenario(text, source, overrides, airframes=airframes)


def loads_scenario(
    text: str, source: str, overrides: Sequence[str] = (), *, airframes: bool = True
) -> Scenario:
    """Validate scenario TOML ``text``; ``source`` names it in messages (usually the path);
    ``airframes`` as for ``load_scenario``."""
    doc = _parse(text, source)
    apply_overrides(doc, overrides)
    where = source if not overrides else f"{source} (with --set {' '.join(overrides)})"
    try:
        sc = _scenario(doc, where, airframes)
    except Refusal as err:
        raise ConfigError(where, err.key, err.rule) from None
    return dataclasses.replace(sc, source=source, overrides=tuple(overrides))


def _parse(text: str, source: str) -> dict[str, Any]:
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as err:
        msg = str(err)
        m = re.search(r"\s*\(at (line \d+, column \d+|end of document)\)$", msg)
        where = m.group(1) if m else "<toml>"
        rule = msg[: m.start()] if m else msg
        raise ConfigError(source, where, f"invalid TOML: {rule}") from None


def apply_overrides(doc: dict[str, Any], overrides: Sequence[str]) -> None:
    """Apply ``KEY=VALUE`` items to a scenario document in place.

    KEY is a dotted path of tables (``controller.neighbour_prediction``,
    ``formation.trajectory.speed_m_s``); VALUE is a TOML value, or a bare word taken as a string.
    Arrays of tables ([[vehicles]], ...) are not addressable: edit the file for those.
    """
    for item in overrides:
        key, eq, raw = item.partition("=")
        key = key.strip()
        if not eq or not key:
            raise ConfigError("--set", item, "must be KEY=VALUE, e.g. controller.solver=daqp")
        try:
            value = tomllib.loads(f"v = {raw.strip()}")["v"]
        except tomllib.TOMLDecodeError:
            if not re.fullmatch(r"[A-Za-z0-9_.+-]+", raw.strip()):
                raise ConfigError(
                    "--set", key, f"not a TOML value: {raw.strip()!r} (quote strings)"
                ) from None
            value = raw.strip()
        parts = key.split(".")
        table: dict[str, Any] = doc
        for i, p in enumerate(parts[:-1]):
            nxt = table.setdefault(p, {})
            if not isinstance(nxt, dict):
                kind = "an array of tables" if isinstance(nxt, list) else "not a table"
                raise ConfigError(
                    "--set", key, f"{'.'.join(parts[: i + 1])} is {kind}: edit the file instead"
                )
            table = nxt
        old = table.get(parts[-1])
        if isinstance(old, dict) or (isinstance(old, list) and old and isinstance(old[0], dict)):
            raise ConfigError("--set", key, "is a table or array of tables: set one of its keys")
        table[parts[-1]] = value


def effective_toml(scenario: Scenario) -> str:
    """The text of the scenario as flown: the file itself, or with its overrides applied."""
    text = Path(scenario.source).read_text(encoding="utf-8")
    if not scenario.overrides:
        return text
    doc = _parse(text, scenario.source)
    apply_overrides(doc, scenario.overrides)
    head = (
        f"# {Path(scenario.source).name} with --set {' '.join(scenario.overrides)}"
        " (written by mavformation; the file's comments are not kept)\n"
    )
    return head + tomli_w.dumps(doc)


def write_scenario_copy(scenario: Scenario, dest: Path) -> bool:
    """Keep the scenario as flown in a run directory; False when it came from no file."""
    if not Path(scenario.source).is_file():
        return False
    dest.write_text(effective_toml(scenario), encoding="utf-8")
    return True


def _scenario(doc: dict[str, Any], source: str, airframes: bool) -> Scenario:
    table = dict(doc)
    extra = frozenset({_VEHICLE_DEFAULTS})
    check_keys(Scenario, table, "", extra=extra, skip=_NOT_IN_FILE)
    if "controller" in table:
        table["controller"] = _controller(table["controller"])
    if "world" in table:
        table["world"] = _world(table["world"], table.get("vehicles"))
    defaults = _vehicle_defaults(table.pop(_VEHICLE_DEFAULTS, {}))
    vehicles = table.pop("vehicles")
    if not isinstance(vehicles, list) or not all(isinstance(v, dict) for v in vehicles):
        raise Refusal(
            "vehicles", f"must be an array of tables ([[vehicles]]), got {kind_name(vehicles)}"
        )
    built = tuple(
        _vehicle(v, f"vehicles[{i}]", defaults, airframes) for i, v in enumerate(vehicles)
    )
    return build(Scenario, table, "", prebuilt={"source": source, "vehicles": built})


def _world(value: object, vehicles: object) -> object:
    """``world = "from_vehicle"`` is ``[world] from_vehicle = <lowest id>``; a [world] that
    derives the world gives no lat_deg/lon_deg/alt_m (they would not be used)."""
    if value == _FROM_VEHICLE:
        listed = vehicles if isinstance(vehicles, list) else []
        ids = [v.get("vehicle_id") for v in listed if isinstance(v, dict)]
        ints = [i for i in ids if isinstance(i, int) and not isinstance(i, bool)]
        return {_FROM_VEHICLE: min(ints)} if ints else value  # no ids: the vehicles' error
    if isinstance(value, str):
        raise Refusal("world", f'must be a table ([world]) or "{_FROM_VEHICLE}", got {value!r}')
    if isinstance(value, dict) and _FROM_VEHICLE in value:
        given = sorted(set(value) - {_FROM_VEHICLE})
        if given:
            raise Refusal(
                f"world.{given[0]}",
                "not with world.from_vehicle: the world is derived from that vehicle's origin",
            )
    return value


def _controller(value: object) -> object:
    """[controller] before MpcConfig is built: the preset ``inner_loop`` fills
    ``inner_loop_tau_s``, ``inner_loop_delay_steps``, ``rho``, ``delta_u_max_m_s2``,
    ``velocity_from_position_tau_s`` and ``disturbance_observer_tau_s`` where they are not given
    (core.inner_loop.INNER_LOOP_PRESETS), and a scalar ``inner_loop_tau_s`` stands for every
    axis."""
    if not isinstance(value, dict):
        return value  # build names the error
    check_keys(MpcConfig, value, "controller", extra=frozenset({_INNER_LOOP}), partial=True)
    table = dict(value)
    if _INNER_LOOP in table:
        name = table.pop(_INNER_LOOP)
        if not isinstance(name, str) or name not in INNER_LOOP_PRESETS:
            choices = ", ".join(repr(k) for k in INNER_LOOP_PRESETS)
            raise Refusal(
                f"controller.{_INNER_LOOP}", f"must be one of {choices}, got {show_value(name)}"
            )
        preset = INNER_LOOP_PRESETS[name]
        table.setdefault("inner_loop_tau_s", list(preset.tau_s))
        ts_s = float_value(table.get("ts_s", MpcConfig.ts_s), "controller.ts_s")
        table.setdefault("inner_loop_delay_steps", preset.delay_steps(ts_s))
        table.setdefault("rho", preset.rho)
        table.setdefault("delta_u_max_m_s2", preset.delta_u_max_m_s2)
        table.setdefault("velocity_from_position_tau_s", preset.velocity_from_position_tau_s)
        table.setdefault("disturbance_observer_tau_s", preset.disturbance_observer_tau_s)
    tau = table.get("inner_loop_tau_s")
    if isinstance(tau, int | float) and not isinstance(tau, bool):
        table["inner_loop_tau_s"] = [tau, tau, tau]
    return table


def _vehicle_defaults(value: object) -> dict[str, Any]:
    if not isinstance(value, dict):
        raise Refusal(_VEHICLE_DEFAULTS, f"must be a table, got {kind_name(value)}")
    table = dict(value)
    profile = table.pop(_PROFILE, DEFAULT_PROFILE)
    out = convert_fields(VehicleParamValues, table, _VEHICLE_DEFAULTS)
    out[_PROFILE] = convert(profile, ProfileName, f"{_VEHICLE_DEFAULTS}.{_PROFILE}")
    return out


def _vehicle(
    table: dict[str, Any], path: str, all_defaults: dict[str, Any], airframes: bool
) -> VehicleSpec:
    """One [[vehicles]] entry: its profile (own, else [vehicle_defaults]'s) gives the airframe,
    [vehicle_defaults] is merged over it and the vehicle's ``params`` over both."""
    check_keys(VehicleSpec, table, path)
    table = dict(table)
    defaults = {k: v for k, v in all_defaults.items() if k != _PROFILE}
    profile = table.pop(_PROFILE, all_defaults[_PROFILE])
    profile = convert(profile, ProfileName, join_path(path, _PROFILE))
    own = table.pop("params", {})
    if not isinstance(own, dict):
        raise Refusal(f"{path}.params", f"must be a table, got {kind_name(own)}")
    own_values = convert_fields(VehicleParamValues, own, f"{path}.params")
    merged = {**defaults, **own_values}

    def where(name: str) -> str:
        if name in own_values or name not in defaults:
            return f"{path}.params.{name}"
        return f"{_VEHICLE_DEFAULTS}.{name} (merged into {path}.params)"

    if airframes:  # imported here: a load without airframes must not import the simulator
        from mavformation.scenario.airframes import profile_params

        profile_params(profile, merged, f"{path}.params", where)
    params = VehicleParamValues(**merged)
    return build(VehicleSpec, table, path, prebuilt={"params": params, _PROFILE: profile})


# --- generic dataclass builder -------------------------------------------------------------------
