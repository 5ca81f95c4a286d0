"""Scenario tables to typed dataclasses: the checks and conversions behind
``mavformation.scenario.load``.

Every table is checked for unknown and missing keys against a dataclass's fields and every value
against the field's type (as parsed by tomllib) before the dataclass validates the rest; a broken
rule is raised as ``Refusal(key_path, rule)``, which the loader turns into a ``ConfigError``
naming the file.
"""

from __future__ import annotations

import dataclasses
import json
import math
import re
import types
import typing
from collections.abc import Callable, Mapping
from datetime import date, datetime, time
from typing import Any, Literal, TypeVar

T = TypeVar("T")


class Refusal(Exception):
    """Internal: a rule broken at a key path; ``loads_scenario`` adds the file name."""

    def __init__(self, key: str, rule: str) -> None:
        super().__init__(key, rule)
        self.key = key
        self.rule = rule


_HINTS: dict[type, dict[str, Any]] = {}


def field_types(cls: type) -> dict[str, Any]:
    """Resolved field types of dataclass ``cls`` (cached)."""
    if cls not in _HINTS:
        _HINTS[cls] = typing.get_type_hints(cls)
    return _HINTS[cls]


def field_map(cls: type) -> dict[str, dataclasses.Field[Any]]:
    return {f.name: f for f in dataclasses.fields(cls) if f.init}


def is_required(f: dataclasses.Field[Any]) -> bool:
    return f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING


def check_keys(
    cls: type,
    table: Mapping[str, object],
    path: str,
    *,
    extra: frozenset[str] = frozenset(),
    skip: frozenset[str] = frozenset(),
    partial: bool = False,
) -> None:
    """Unknown keys, then (unless ``partial``) missing required keys, against ``cls``'s fields."""
    fmap = field_map(cls)
    allowed = (set(fmap) - skip) | extra
    for key in table:
        if key not in allowed:
            names = ", ".join(sorted(allowed))
            raise Refusal(join_path(path, key), f"unknown key (allowed here: {names})")
    for name, f in fmap.items():
        if not partial and is_required(f) and name not in skip and name not in table:
            raise Refusal(join_path(path, name), "missing required key")


def convert_fields(cls: type, table: Mapping[str, object], path: str) -> dict[str, Any]:
    """Type-check and convert every key of ``table`` to ``cls``'s field types (no construction)."""
    check_keys(cls, table, path, partial=True)
    hints = field_types(cls)
    return {k: convert(v, hints[k], join_path(path, k)) for k, v in table.items()}


def build(
    cls: type[T],
    table: Mapping[str, object],
    path: str,
    prebuilt: Mapping[str, Any] | None = None,
) -> T:
    """Check keys, convert values and construct ``cls``; ``prebuilt`` fields are passed as is."""
    prebuilt = prebuilt or {}
    skip = frozenset(prebuilt)
    check_keys(cls, table, path, skip=skip)
    hints = field_types(cls)
    kwargs = {
        k: convert(v, hints[k], join_path(path, k)) for k, v in table.items() if k not in skip
    }
    kwargs.update(prebuilt)
    return construct(cls, kwargs, path, lambda name: join_path(path, name))


def construct(cls: type[T], kwargs: dict[str, Any], path: str, where: Callable[[str], str]) -> T:
    """``cls(**kwargs)``, turning its ``"<field>: <rule>"`` ValueError into a keyed error."""
    try:
        return cls(**kwargs)
    except (ValueError, ArithmeticError) as err:
        msg = str(err)
        head, sep, rule = msg.partition(": ")
        first = re.split(r"[.\[]", head, maxsplit=1)[0]
        if sep and first in field_map(cls):
            raise Refusal(where(first) + head[len(first) :], rule) from None
        raise Refusal(path or "<top level>", msg) from None


def convert(value: object, tp: Any, path: str) -> Any:
    """Check ``value`` (as parsed by tomllib) against type ``tp`` and convert it."""
    origin = typing.get_origin(tp)
    if origin in (types.UnionType, typing.Union):  # X | None: TOML has no null, so it is X
        (inner,) = [a for a in typing.get_args(tp) if a is not type(None)]
        return convert(value, inner, path)
    if origin is Literal:
        allowed = typing.get_args(tp)
        if not isinstance(value, str) or value not in allowed:
            choices = ", ".join(repr(a) for a in allowed)
            raise Refusal(path, f"must be one of {choices}, got {show_value(value)}")
        return value
    if origin is tuple:
        return _convert_tuple(value, typing.get_args(tp), path)
    if isinstance(tp, type) and dataclasses.is_dataclass(tp):
        if not isinstance(value, dict):
            raise Refusal(path, f"must be a table, got {kind_name(value)}")
        return build(tp, value, path)
    if tp is bool:
        if not isinstance(value, bool):
            raise Refusal(path, f"must be a boolean (true/false), got {kind_name(value)}")
        return value
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise Refusal(path, f"must be an integer, got {kind_name(value)}")
        return value
    if tp is float:
        return float_value(value, path)
    if tp is str:
        if not isinstance(value, str):
            raise Refusal(path, f"must be a string, got {kind_name(value)}")
        return value
    raise TypeError(f"{path}: no TOML conversion for field type {tp!r}")  # a bug, not bad input


def _convert_tuple(value: object, args: tuple[Any, ...], path: str) -> tuple[Any, ...]:
    if len(args) == 2 and args[1] is Ellipsis:  # tuple[X, ...]: an array (of tables)
        if not isinstance(value, list):
            raise Refusal(path, f"must be an array, got {kind_name(value)}")
        return tuple(convert(v, args[0], f"{path}[{i}]") for i, v in enumerate(value))
    if not isinstance(value, list) or len(value) != len(args):
        what = f"{len(value)} items" if isinstance(value, list) else kind_name(value)
        raise Refusal(path, f"must be an array of {len(args)} numbers, got {what}")
    return tuple(
        convert(v, a, f"{path}[{i}]") for i, (v, a) in enumerate(zip(value, args, strict=True))
    )


def float_value(value: object, path: str) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise Refusal(path, f"must be a number, got {kind_name(value)}")
    try:
        out = float(value)
    except OverflowError:
        raise Refusal(path, "must be finite, the integer is too large for a float") from None
    if not math.isfinite(out):
        raise Refusal(path, f"must be finite, got {value!r}")
    return out


def join_path(path: str, key: str) -> str:
    """A key path as written in TOML: keys that are not bare (empty, dotted, spaced) quoted."""
    bare = bool(key) and all(c.isalnum() or c in "-_" for c in key)
    name = key if bare else json.dumps(key)
    return f"{path}.{name}" if path else name


def kind_name(value: object) -> str:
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
            return name if isinstance(value, list | dict) else f"{name} {show_value(value)}"
    return type(value).__name__


def show_value(value: object) -> str:
    text = repr(value) if not isinstance(value, bool) else str(value).lower()
    return text if len(text) <= 40 else text[:37] + "..."
