"""A small TOML writer for scenario documents (tables, arrays of tables, scalars, scalar arrays).

Used to keep a run directory's ``scenario.toml`` equal to what was flown when ``--set`` changed
the file's values; ``tomllib.loads(dumps(doc)) == doc`` is held by tests for every scenario file.
"""

from __future__ import annotations

import datetime
import json
import math
import re
from collections.abc import Mapping
from typing import Any

_BARE = re.compile(r"^[A-Za-z0-9_-]+$")


def key(k: str) -> str:
    """A TOML key: bare when it can be, else a basic string."""
    return k if _BARE.match(k) else json.dumps(k, ensure_ascii=False)


def value(v: Any) -> str:
    """An inline TOML value of what tomllib returns (nan/inf floats and date/times included)."""
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        if math.isnan(v):
            return "nan"
        if math.isinf(v):
            return "inf" if v > 0 else "-inf"
        return repr(v)
    if isinstance(v, str):
        return json.dumps(v, ensure_ascii=False)  # a TOML basic string
    if isinstance(v, list):
        return "[" + ", ".join(value(x) for x in v) + "]"
    if isinstance(v, Mapping):
        return "{" + ", ".join(f"{key(k)} = {value(x)}" for k, x in v.items()) + "}"
    if isinstance(v, (datetime.date, datetime.time)):  # datetime is a date
        return v.isoformat()
    raise TypeError(f"cannot write {type(v).__name__} as TOML")


def _is_table_array(v: Any) -> bool:
    return isinstance(v, list) and bool(v) and all(isinstance(x, Mapping) for x in v)


def _emit(doc: Mapping[str, Any], path: list[str], out: list[str]) -> None:
    for k, v in doc.items():  # scalars (and inline values) first: they belong to this table
        if not isinstance(v, Mapping) and not _is_table_array(v):
            out.append(f"{key(k)} = {value(v)}")
    for k, v in doc.items():
        name = ".".join(key(p) for p in [*path, k])
        if isinstance(v, Mapping):
            out.extend(["", f"[{name}]"])
            _emit(v, [*path, k], out)
        elif _is_table_array(v):
            for item in v:
                out.extend(["", f"[[{name}]]"])
                _emit(item, [*path, k], out)


def dumps(doc: Mapping[str, Any]) -> str:
    out: list[str] = []
    _emit(doc, [], out)
    return "\n".join(out).lstrip("\n") + "\n"
