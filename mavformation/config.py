"""Scenario files: TOML -> frozen, validated dataclasses. The only place TOML is read.

A TOML key is a dataclass field name; every table is checked for unknown and missing keys and
every value for its type before the dataclass validates the rest. All errors are ``ConfigError``
with the message ``"<file>: <key path>: <rule broken>"``, e.g.
``"fig9b.toml: vehicles[1].collision[0].d_m: every component must be >= 0, got (0.0, -1.0, 0.0)"``.
Format: ``docs/scenarios.md``.
"""

from __future__ import annotations

import dataclasses
import json
import math
import re
import tomllib
import types
import typing
from collections.abc import Callable, Mapping, Sequence
from datetime import date, datetime, time
from pathlib import Path
from typing import Any, Literal, TypeVar

import tomli_w

from mavformation.config_schema import (
    DisturbanceSpec,
    Scenario,
    VehicleSpec,
    WorldReference,
)
from mavformation.core.inner_loop import INNER_LOOP_PRESETS
from mavformation.core.params import MpcConfig
from sim_vehicles.params import VehicleParams
from sim_vehicles.profiles import DEFAULT_PROFILE, ProfileName, check_params, get_profile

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

T = TypeVar("T")


class ConfigError(ValueError):
    """A scenario file broke a rule; ``str(err)`` is ``"<file>: <key path>: <rule>"``."""

    def __init__(self, source: str, key: str, rule: str) -> None:
        super().__init__(f"{source}: {key}: {rule}")
        self.source = source
        self.key = key
        self.rule = rule


class _Refusal(Exception):
    """Internal: a rule broken at a key path; ``loads_scenario`` adds the file name."""

    def __init__(self, key: str, rule: str) -> None:
        super().__init__(key, rule)
        self.key = key
        self.rule = rule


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


def load_scenario(path: str | Path, overrides: Sequence[str] = ()) -> Scenario:
    """Read and validate the scenario file at ``path``, with ``--set KEY=VALUE`` overrides."""
    source = str(path)
    try:
        text = Path(path).read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as err:
        raise ConfigError(source, "<file>", f"cannot read: {err}") from None
    return loads_scenario(text, source, overrides)


def loads_scenario(text: str, source: str, overrides: Sequence[str] = ()) -> Scenario:
    """Validate scenario TOML ``text``; ``source`` names it in messages (usually the path)."""
    doc = _parse(text, source)
    apply_overrides(doc, overrides)
    where = source if not overrides else f"{source} (with --set {' '.join(overrides)})"
    try:
        sc = _scenario(doc, where)
    except _Refusal as err:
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


def _scenario(doc: dict[str, Any], source: str) -> Scenario:
    table = dict(doc)
    extra = frozenset({_VEHICLE_DEFAULTS})
    _check_keys(Scenario, table, "", extra=extra, skip=_NOT_IN_FILE)
    if "controller" in table:
        table["controller"] = _controller(table["controller"])
    defaults = _vehicle_defaults(table.pop(_VEHICLE_DEFAULTS, {}))
    vehicles = table.pop("vehicles")
    if not isinstance(vehicles, list) or not all(isinstance(v, dict) for v in vehicles):
        raise _Refusal(
            "vehicles", f"must be an array of tables ([[vehicles]]), got {_kind(vehicles)}"
        )
    built = tuple(_vehicle(v, f"vehicles[{i}]", defaults) for i, v in enumerate(vehicles))
    return _build(Scenario, table, "", prebuilt={"source": source, "vehicles": built})


def _controller(value: object) -> object:
    """[controller] before MpcConfig is built: the preset ``inner_loop`` fills
    ``inner_loop_tau_s``, ``inner_loop_delay_steps``, ``rho``, ``delta_u_max_m_s2`` and
    ``velocity_from_position_tau_s`` where they are not given
    (core.inner_loop.INNER_LOOP_PRESETS), and a scalar ``inner_loop_tau_s`` stands for every
    axis."""
    if not isinstance(value, dict):
        return value  # _build names the error
    _check_keys(MpcConfig, value, "controller", extra=frozenset({_INNER_LOOP}), partial=True)
    table = dict(value)
    if _INNER_LOOP in table:
        name = table.pop(_INNER_LOOP)
        if not isinstance(name, str) or name not in INNER_LOOP_PRESETS:
            choices = ", ".join(repr(k) for k in INNER_LOOP_PRESETS)
            raise _Refusal(
                f"controller.{_INNER_LOOP}", f"must be one of {choices}, got {_show(name)}"
            )
        preset = INNER_LOOP_PRESETS[name]
        table.setdefault("inner_loop_tau_s", list(preset.tau_s))
        ts_s = _float(table.get("ts_s", MpcConfig.ts_s), "controller.ts_s")
        table.setdefault("inner_loop_delay_steps", preset.delay_steps(ts_s))
        table.setdefault("rho", preset.rho)
        table.setdefault("delta_u_max_m_s2", preset.delta_u_max_m_s2)
        table.setdefault("velocity_from_position_tau_s", preset.velocity_from_position_tau_s)
    tau = table.get("inner_loop_tau_s")
    if isinstance(tau, int | float) and not isinstance(tau, bool):
        table["inner_loop_tau_s"] = [tau, tau, tau]
    return table


def _vehicle_defaults(value: object) -> dict[str, Any]:
    if not isinstance(value, dict):
        raise _Refusal(_VEHICLE_DEFAULTS, f"must be a table, got {_kind(value)}")
    table = dict(value)
    profile = table.pop(_PROFILE, DEFAULT_PROFILE)
    out = _convert_fields(VehicleParams, table, _VEHICLE_DEFAULTS)
    out[_PROFILE] = _convert(profile, ProfileName, f"{_VEHICLE_DEFAULTS}.{_PROFILE}")
    return out


def _vehicle(table: dict[str, Any], path: str, all_defaults: dict[str, Any]) -> VehicleSpec:
    """One [[vehicles]] entry: its profile (own, else [vehicle_defaults]'s) gives the airframe,
    [vehicle_defaults] is merged over it and the vehicle's ``params`` over both."""
    _check_keys(VehicleSpec, table, path)
    table = dict(table)
    defaults = {k: v for k, v in all_defaults.items() if k != _PROFILE}
    profile = table.pop(_PROFILE, all_defaults[_PROFILE])
    profile = _convert(profile, ProfileName, _join(path, _PROFILE))
    own = table.pop("params", {})
    if not isinstance(own, dict):
        raise _Refusal(f"{path}.params", f"must be a table, got {_kind(own)}")
    own_values = _convert_fields(VehicleParams, own, f"{path}.params")
    base = dataclasses.asdict(get_profile(profile).airframe)
    merged = {**base, **defaults, **own_values}

    def where(name: str) -> str:
        if name in own_values or name not in defaults:
            return f"{path}.params.{name}"
        return f"{_VEHICLE_DEFAULTS}.{name} (merged into {path}.params)"

    params = _construct(VehicleParams, merged, f"{path}.params", where)
    try:
        check_params(profile, params)
    except ValueError as err:
        field, _, rule = str(err).partition(": ")
        raise _Refusal(where(field), rule) from None
    return _build(VehicleSpec, table, path, prebuilt={"params": params, _PROFILE: profile})


# --- generic dataclass builder -------------------------------------------------------------------


_HINTS: dict[type, dict[str, Any]] = {}


def _hints(cls: type) -> dict[str, Any]:
    """Resolved field types of dataclass ``cls`` (cached)."""
    if cls not in _HINTS:
        _HINTS[cls] = typing.get_type_hints(cls)
    return _HINTS[cls]


def _field_map(cls: type) -> dict[str, dataclasses.Field[Any]]:
    return {f.name: f for f in dataclasses.fields(cls) if f.init}


def _required(f: dataclasses.Field[Any]) -> bool:
    return f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING


def _check_keys(
    cls: type,
    table: Mapping[str, object],
    path: str,
    *,
    extra: frozenset[str] = frozenset(),
    skip: frozenset[str] = frozenset(),
    partial: bool = False,
) -> None:
    """Unknown keys, then (unless ``partial``) missing required keys, against ``cls``'s fields."""
    fmap = _field_map(cls)
    allowed = (set(fmap) - skip) | extra
    for key in table:
        if key not in allowed:
            names = ", ".join(sorted(allowed))
            raise _Refusal(_join(path, key), f"unknown key (allowed here: {names})")
    for name, f in fmap.items():
        if not partial and _required(f) and name not in skip and name not in table:
            raise _Refusal(_join(path, name), "missing required key")


def _convert_fields(cls: type, table: Mapping[str, object], path: str) -> dict[str, Any]:
    """Type-check and convert every key of ``table`` to ``cls``'s field types (no construction)."""
    _check_keys(cls, table, path, partial=True)
    hints = _hints(cls)
    return {k: _convert(v, hints[k], _join(path, k)) for k, v in table.items()}


def _build(
    cls: type[T],
    table: Mapping[str, object],
    path: str,
    prebuilt: Mapping[str, Any] | None = None,
) -> T:
    """Check keys, convert values and construct ``cls``; ``prebuilt`` fields are passed as is."""
    prebuilt = prebuilt or {}
    skip = frozenset(prebuilt)
    _check_keys(cls, table, path, skip=skip)
    hints = _hints(cls)
    kwargs = {k: _convert(v, hints[k], _join(path, k)) for k, v in table.items() if k not in skip}
    kwargs.update(prebuilt)
    return _construct(cls, kwargs, path, lambda name: _join(path, name))


def _construct(cls: type[T], kwargs: dict[str, Any], path: str, where: Callable[[str], str]) -> T:
    """``cls(**kwargs)``, turning its ``"<field>: <rule>"`` ValueError into a keyed error."""
    try:
        return cls(**kwargs)
    except (ValueError, ArithmeticError) as err:
        msg = str(err)
        head, sep, rule = msg.partition(": ")
        first = re.split(r"[.\[]", head, maxsplit=1)[0]
        if sep and first in _field_map(cls):
            raise _Refusal(where(first) + head[len(first) :], rule) from None
        raise _Refusal(path or "<top level>", msg) from None


def _convert(value: object, tp: Any, path: str) -> Any:
    """Check ``value`` (as parsed by tomllib) against type ``tp`` and convert it."""
    origin = typing.get_origin(tp)
    if origin in (types.UnionType, typing.Union):  # X | None: TOML has no null, so it is X
        (inner,) = [a for a in typing.get_args(tp) if a is not type(None)]
        return _convert(value, inner, path)
    if origin is Literal:
        allowed = typing.get_args(tp)
        if not isinstance(value, str) or value not in allowed:
            choices = ", ".join(repr(a) for a in allowed)
            raise _Refusal(path, f"must be one of {choices}, got {_show(value)}")
        return value
    if origin is tuple:
        return _convert_tuple(value, typing.get_args(tp), path)
    if isinstance(tp, type) and dataclasses.is_dataclass(tp):
        if not isinstance(value, dict):
            raise _Refusal(path, f"must be a table, got {_kind(value)}")
        return _build(tp, value, path)
    if tp is bool:
        if not isinstance(value, bool):
            raise _Refusal(path, f"must be a boolean (true/false), got {_kind(value)}")
        return value
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise _Refusal(path, f"must be an integer, got {_kind(value)}")
        return value
    if tp is float:
        return _float(value, path)
    if tp is str:
        if not isinstance(value, str):
            raise _Refusal(path, f"must be a string, got {_kind(value)}")
        return value
    raise TypeError(f"{path}: no TOML conversion for field type {tp!r}")  # a bug, not bad input


def _convert_tuple(value: object, args: tuple[Any, ...], path: str) -> tuple[Any, ...]:
    if len(args) == 2 and args[1] is Ellipsis:  # tuple[X, ...]: an array (of tables)
        if not isinstance(value, list):
            raise _Refusal(path, f"must be an array, got {_kind(value)}")
        return tuple(_convert(v, args[0], f"{path}[{i}]") for i, v in enumerate(value))
    if not isinstance(value, list) or len(value) != len(args):
        what = f"{len(value)} items" if isinstance(value, list) else _kind(value)
        raise _Refusal(path, f"must be an array of {len(args)} numbers, got {what}")
    return tuple(
        _convert(v, a, f"{path}[{i}]") for i, (v, a) in enumerate(zip(value, args, strict=True))
    )


def _float(value: object, path: str) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise _Refusal(path, f"must be a number, got {_kind(value)}")
    try:
        out = float(value)
    except OverflowError:
        raise _Refusal(path, "must be finite, the integer is too large for a float") from None
    if not math.isfinite(out):
        raise _Refusal(path, f"must be finite, got {value!r}")
    return out


def _join(path: str, key: str) -> str:
    """A key path as written in TOML: keys that are not bare (empty, dotted, spaced) quoted."""
    bare = bool(key) and all(c.isalnum() or c in "-_" for c in key)
    name = key if bare else json.dumps(key)
    return f"{path}.{name}" if path else name


def _kind(value: object) -> str:
    """TOML's name for the type of a parsed value, with the value when short."""
    names: list[tuple[type, str]] = [
        (bool, "boolean"),
        (int, "integer"),
        (float, "float"),
        (str, "string"),
        (list, "array"),
        (dict, "table"),
        (datetime, "datetime"),
        (date, "date"),
        (time, "time"),
    ]
    for t, name in names:
        if isinstance(value, t):
            return name if isinstance(value, list | dict) else f"{name} {_show(value)}"
    return type(value).__name__


def _show(value: object) -> str:
    text = repr(value) if not isinstance(value, bool) else str(value).lower()
    return text if len(text) <= 40 else text[:37] + "..."
