"""A sweep spec: which scenarios a sweep flies (docs/sweeps.md). Loaded from TOML in one place;
every error names the file, the key and the rule, before anything runs.

    name = "random_formations"
    set = ["controller.solver=daqp"]        # --set items applied to every case
    recovery_window_s = 8.0                 # "recovered": back within recovery_tol_m this long
    recovery_tol_m = 0.3                    #   after the last push ends
    rule_tol_m = 0.05                       # "rule held": realised margin >= -rule_tol_m

    [random]                                # seeded randomized formations (generate.py)
    seeds = [1, 1000]                       # first and last seed, inclusive
    vehicles = [3, 10]
    ...

    [faults]                                # neighbour states through a faulty network
    loss = 0.2                              #   (mavformation.launch.faults.FaultSpec fields)
    jitter_ms = 50.0

    [[grid]]                                # parameter grids over existing scenario files
    scenario = "../scenarios/paper_fig10.toml"     # relative to the spec file
    [grid.set]
    "controller.neighbour_prediction" = ["hold", "constant_velocity"]
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Any

from mavformation.launch.faults import FaultSpec
from mavformation.sweep.crossings import CrossingFormations

MAX_SEED = 2**32 - 1
MAX_CASES = 100_000


class SweepSpecError(ValueError):
    """A bad sweep spec: the message names file, key and rule."""


@dataclass(frozen=True)
class RandomFormations:
    """The randomized generator's ranges (docs/sweeps.md); [lo, hi] pairs are inclusive."""

    seeds: tuple[int, int] = (1, 100)
    vehicles: tuple[int, int] = (3, 10)
    spacing_m: tuple[float, float] = (1.2, 1.7)
    d_m: float = 1.0  # safety distance of every rule (per axis for the paper's rule)
    rule_radius_m: float = 2.6  # a rule against every neighbour whose slot is this close
    push_n: tuple[float, float] = (0.9, 1.5)  # push magnitude, within the lateral authority
    pushed: tuple[int, int] = (1, 2)  # how many vehicles are pushed
    push_duration_s: tuple[float, float] = (2.0, 5.0)
    push_kinds: tuple[str, ...] = ("step", "ramp", "gust")
    turn_probability: float = 0.5
    turn_deg: tuple[float, float] = (-90.0, 90.0)
    speed_m_s: float = 0.5
    duration_s: float = 30.0
    collision_axes: str = "dominant"
    neighbour_prediction: str = "hold"

    def __post_init__(self) -> None:
        lo, hi = self.seeds
        if not (0 <= lo <= hi <= MAX_SEED):
            raise ValueError(f"seeds: must be [first, last] with 0 <= first <= last <= {MAX_SEED}")
        if hi - lo + 1 > MAX_CASES:
            raise ValueError(f"seeds: at most {MAX_CASES} seeds in one sweep, got {hi - lo + 1}")
        _range("vehicles", self.vehicles, 2, 200)
        _range("spacing_m", self.spacing_m, 0.6, 50.0)
        _range("push_n", self.push_n, 0.0, 100.0)
        _range("pushed", self.pushed, 0, 200)
        _range("push_duration_s", self.push_duration_s, 0.1, 1000.0)
        _range("turn_deg", self.turn_deg, -360.0, 360.0)
        for name in ("d_m", "rule_radius_m", "speed_m_s", "duration_s"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"{name}: must be finite and > 0, got {v!r}")
        if not 0.0 <= self.turn_probability <= 1.0:
            raise ValueError(f"turn_probability: must be in [0, 1], got {self.turn_probability!r}")
        bad = [k for k in self.push_kinds if k not in ("step", "ramp", "gust")]
        if bad or not self.push_kinds:
            raise ValueError(f"push_kinds: each must be step, ramp or gust, got {bad or '[]'}")
        if self.collision_axes not in ("all", "dominant"):
            raise ValueError(
                f"collision_axes: must be 'all' or 'dominant', got {self.collision_axes!r}"
            )
        if self.neighbour_prediction not in ("hold", "constant_velocity", "shared_plan"):
            raise ValueError(
                "neighbour_prediction: must be 'hold', 'constant_velocity' or 'shared_plan' "
                "(with controller.separation_rule=halfspace in set), "
                f"got {self.neighbour_prediction!r}"
            )


def _range(name: str, pair: tuple[float, float], lo: float, hi: float) -> None:
    a, b = pair
    if not (lo <= a <= b <= hi):
        raise ValueError(f"{name}: must be [low, high] with {lo:g} <= low <= high <= {hi:g}")


@dataclass(frozen=True)
class GridSweep:
    """One scenario file flown over the cartesian product of ``set`` (key -> values)."""

    scenario: Path
    set: tuple[tuple[str, tuple[Any, ...]], ...] = ()


@dataclass(frozen=True)
class SweepSpec:
    name: str
    source: str
    random: RandomFormations | None = None
    grids: tuple[GridSweep, ...] = ()
    set: tuple[str, ...] = ()
    recovery_window_s: float = 8.0
    recovery_tol_m: float = 0.3
    rule_tol_m: float = 0.05
    faults: FaultSpec | None = None  # the neighbour states' network (offline medium faults)
    crossings: CrossingFormations | None = None  # formation changes where vehicles cross


_TOP = {
    "name", "set", "recovery_window_s", "recovery_tol_m", "rule_tol_m", "random", "grid", "faults",
    "crossings",
}  # fmt: skip


def load_sweep_spec(path: str | Path) -> SweepSpec:
    """Parse and validate a sweep spec file (SweepSpecError naming file, key and rule)."""
    p = Path(path)
    src = str(p)
    try:
        doc = tomllib.loads(p.read_text())
    except OSError as exc:
        raise SweepSpecError(f"{src}: cannot read: {exc.strerror}") from None
    except tomllib.TOMLDecodeError as exc:
        raise SweepSpecError(f"{src}: not valid TOML: {exc}") from None

    def fail(key: str, rule: str) -> SweepSpecError:
        return SweepSpecError(f"error: {src}: {key}: {rule}")

    unknown = sorted(set(doc) - _TOP)
    if unknown:
        raise fail(unknown[0], f"unknown key (known: {', '.join(sorted(_TOP))})")
    name = doc.get("name", p.stem)
    if not isinstance(name, str) or not name.strip():
        raise fail("name", "must be a non-empty string")
    sets = doc.get("set", [])
    if not (isinstance(sets, list) and all(isinstance(s, str) and "=" in s for s in sets)):
        raise fail("set", 'must be a list of "KEY=VALUE" strings')
    numbers: dict[str, float] = {}
    for key in ("recovery_window_s", "recovery_tol_m", "rule_tol_m"):
        if key in doc:
            v = doc[key]
            if isinstance(v, bool) or not isinstance(v, int | float) or not v >= 0:
                raise fail(key, f"must be a number >= 0, got {v!r}")
            numbers[key] = float(v)
    random = None
    if "random" in doc:
        random = _random(doc["random"], fail)
    crossings = None
    if "crossings" in doc:
        crossings = _random(doc["crossings"], fail, CrossingFormations, "crossings")
    grids = tuple(_grid(g, k, p.parent, fail) for k, g in enumerate(_tables(doc, "grid", fail)))
    if random is None and crossings is None and not grids:
        raise fail(
            "random", "a sweep needs a [random] table or at least one [[grid]] (or [crossings])"
        )
    faults = _faults(doc["faults"], fail) if "faults" in doc else None
    return SweepSpec(
        name, src, random, grids, tuple(sets), **numbers, faults=faults, crossings=crossings
    )


def _faults(table: object, fail: Any) -> FaultSpec:
    if not isinstance(table, dict):
        raise fail("faults", "must be a table of mavformation.launch.faults.FaultSpec fields")
    known = [f.name for f in fields(FaultSpec)]
    for key in table:
        if key not in known:
            raise fail(f"faults.{key}", f"unknown key (known: {', '.join(known)})")
    try:
        return FaultSpec(**table)
    except ValueError as exc:  # "fault NAME: rule"
        name, rule = str(exc).removeprefix("fault ").split(": ", 1)
        raise fail(f"faults.{name}", rule) from None


def _tables(doc: dict[str, Any], key: str, fail: Any) -> list[dict[str, Any]]:
    v = doc.get(key, [])
    if not isinstance(v, list) or not all(isinstance(t, dict) for t in v):
        raise fail(key, f"must be an array of tables ([[{key}]])")
    return v


def _random(table: object, fail: Any, cls: Any = RandomFormations, top: str = "random") -> Any:
    """A generator's table (``[random]``: RandomFormations, ``[crossings]``: CrossingFormations)."""
    if not isinstance(table, dict):
        raise fail(top, "must be a table")
    known = {f.name: f for f in fields(cls)}
    kwargs: dict[str, Any] = {}
    for key, value in table.items():
        if key not in known:
            raise fail(f"{top}.{key}", f"unknown key (known: {', '.join(known)})")
        default = getattr(cls(), key)
        if isinstance(default, tuple):
            free = key in ("push_kinds", "speeds_m_s")  # lists of any length
            if not isinstance(value, list) or (not free and len(value) != 2):
                raise fail(f"{top}.{key}", f"must be a list like {list(default)}")
            kind = str if key == "push_kinds" else type(default[0])
            if not all(_is(v, kind) for v in value):
                raise fail(f"{top}.{key}", f"every element must be {kind.__name__}, got {value!r}")
            value = tuple(float(v) if kind is float else v for v in value)
        elif not _is(value, type(default)):
            raise fail(f"{top}.{key}", f"must be {type(default).__name__}, got {value!r}")
        kwargs[key] = float(value) if isinstance(default, float) else value
    try:
        return cls(**kwargs)
    except ValueError as exc:
        raise fail(f"{top}." + str(exc).split(":")[0], str(exc).split(": ", 1)[1]) from None


def _is(value: object, kind: type) -> bool:
    if isinstance(value, bool):
        return kind is bool
    if kind is float:
        return isinstance(value, int | float) and math.isfinite(value)
    return isinstance(value, kind)


def _grid(table: dict[str, Any], k: int, base: Path, fail: Any) -> GridSweep:
    key = f"grid[{k}]"
    unknown = sorted(set(table) - {"scenario", "set"})
    if unknown:
        raise fail(f"{key}.{unknown[0]}", "unknown key (known: scenario, set)")
    scen = table.get("scenario")
    if not isinstance(scen, str):
        raise fail(f"{key}.scenario", "required: the scenario file (relative to the spec)")
    path = (base / scen).resolve()
    if not path.is_file():
        raise fail(f"{key}.scenario", f"no such file: {path}")
    sets = table.get("set", {})
    if not isinstance(sets, dict):
        raise fail(f"{key}.set", 'must be a table of "KEY" = [values]')
    items = []
    for name, values in sets.items():
        if not isinstance(values, list) or not values:
            raise fail(f"{key}.set.{name}", "must be a non-empty list of values")
        items.append((name, tuple(values)))
    return GridSweep(path, tuple(items))
