"""Scenario files: the paper's files load, values round-trip, the documented keys and defaults are
the dataclasses'. Refusals: test_config_refusals.py, test_config_rules.py; overrides and the
mutation property: test_config_overrides.py."""

from __future__ import annotations

import dataclasses
import math
import re
import tomllib
from pathlib import Path

import pytest

from mavformation.core.params import CollisionRule, FormationSlot, MpcConfig, StructureTrajectory
from mavformation.scenario.airframes import vehicle_params
from mavformation.scenario.load import (
    ConfigError,
    DisturbanceSpec,
    Scenario,
    VehicleSpec,
    WorldReference,
    load_scenario,
    loads_scenario,
)
from mavformation.scenario.vehicle_keys import VehicleParamValues
from sim_vehicles.physics.params import VehicleParams
from tests.support.scenario_text import BASE, DOC, PAPER_FILES, SCENARIOS, SRC, edit

# --- the paper's files ---------------------------------------------------------------------------


@pytest.mark.parametrize("stem", PAPER_FILES)
def test_paper_file_loads(stem: str) -> None:
    path = SCENARIOS / f"{stem}.toml"
    s = load_scenario(path)
    assert s.name == stem and s.source == str(path)
    assert s.controller == MpcConfig()  # Section IV of the paper, spelled out in every file
    assert s.formation.trajectory == StructureTrajectory(
        origin_enu_m=(0.0, 2.0, 2.0), speed_m_s=0.5
    )
    assert [v.vehicle_id for v in s.vehicles] == [1, 2, 3]
    assert all(vehicle_params(v) == VehicleParams() for v in s.vehicles)  # Table I
    assert s.world == WorldReference() and s.start == "air"
    assert s.description


def _load(stem: str) -> Scenario:
    return load_scenario(SCENARIOS / f"{stem}.toml")


def _slots(s: Scenario) -> dict[int, tuple[float, float, float]]:
    return {slot.vehicle_id: slot.offset_m for slot in s.formation.slots}


def _rules(s: Scenario) -> dict[tuple[int, int], tuple[float, float, float]]:
    return {(v.vehicle_id, r.neighbour_id): r.d_m for v in s.vehicles for r in v.collision}


def _starts(s: Scenario) -> dict[int, tuple[float, float, float]]:
    return {v.vehicle_id: v.start_enu_m for v in s.vehicles}


# Source: Viana et al. 2015, Section IV and eqs (39)-(42); tools/scenarios/ comments.
TRIANGLE = {1: (0.0, 0.0, 0.0), 2: (-2.6, 1.5, 0.0), 3: (-2.6, -1.5, 0.0)}
LINE_START = {1: (0.0, 2.0, 2.0), 2: (-2.0, 2.0, 2.0), 3: (-4.0, 2.0, 2.0)}


def test_fig8_is_the_papers() -> None:
    s = _load("paper_fig8")
    assert _starts(s) == LINE_START and _slots(s) == TRIANGLE
    assert s.disturbances == () and _rules(s) == {} and s.duration_s == 25.0


@pytest.mark.parametrize("stem", ["paper_fig9a", "paper_fig9b", "paper_fig9b_paper_force"])
def test_fig9_files(stem: str) -> None:
    s = _load(stem)
    assert _starts(s) == LINE_START and _slots(s) == TRIANGLE
    (d,) = s.disturbances
    assert (d.vehicle_id, d.kind) == (2, "step")
    assert d.force_enu_n[0] == 0.0 and d.force_enu_n[1] < 0.0 and d.force_enu_n[2] == 0.0
    assert _rules(s) == ({} if stem == "paper_fig9a" else {(2, 1): (0.0, 1.45, 0.0)})
    if stem == "paper_fig9b_paper_force":
        assert d.force_enu_n == (0.0, -1.2, 0.0)  # the paper's force, exactly


def test_fig10_files() -> None:
    s, free = _load("paper_fig10"), _load("paper_fig10_free")
    assert _rules(s) == {(1, 2): (0.0, 1.0, 0.0), (2, 1): (0.0, 1.0, 0.0)}
    (d,) = s.disturbances
    assert d.vehicle_id == 2 and d.force_enu_n[1] < 0.0
    assert _rules(free) == {}
    assert _without_rules(s) == _without_rules(free)


def test_fig11_files() -> None:
    s, free = _load("paper_fig11"), _load("paper_fig11_free")
    assert _starts(s) == {1: (0.0, 2.0, 2.0), 2: (0.0, 3.0, 2.0), 3: (0.0, 1.0, 2.0)}
    assert _slots(s) == {1: (0.0, 0.0, 0.0), 2: (0.0, 1.0, 0.0), 3: (0.0, -1.0, 0.0)}
    d95 = (0.0, 0.95, 0.0)
    assert _rules(s) == {(1, 2): d95, (1, 3): d95, (2, 1): d95, (2, 3): d95}  # vehicle 3: none
    (d,) = s.disturbances
    assert d.vehicle_id == 3 and d.force_enu_n[1] > 0.0  # +y: toward vehicle 1
    assert _rules(free) == {}
    assert _without_rules(s) == _without_rules(free)


def test_fig9_pair_differs_only_by_the_rule() -> None:
    assert _without_rules(_load("paper_fig9a")) == _without_rules(_load("paper_fig9b"))


def _without_rules(s: Scenario) -> Scenario:
    """The scenario with its collision rules, name, source and description blanked."""
    vehicles = tuple(dataclasses.replace(v, collision=()) for v in s.vehicles)
    return dataclasses.replace(s, name="x", source="x", description="", vehicles=vehicles)


# --- round trip ----------------------------------------------------------------------------------


def test_round_trip_of_every_table() -> None:
    s = loads_scenario(BASE, SRC)
    assert (s.name, s.source, s.description) == ("base", SRC, "every table")
    assert s.duration_s == 25.0 and s.settle_time_s == 8.0 and isinstance(s.settle_time_s, float)
    assert s.start == "ground" and s.protection_radius_m == 0.25
    assert s.controller == MpcConfig(
        horizon_n=60,
        control_horizon_m=4,
        phi_max_deg=12.5,
        zero_axis_rule="order",
        reference_preview=False,
        r_min_enu_m=(-50.0, -50.0, 0.0),
    )
    assert s.formation.trajectory == StructureTrajectory(
        origin_enu_m=(0.0, 2.0, 2.0), speed_m_s=0.5, yaw_rate_rad_s=0.1
    )
    assert s.formation.slots == (
        FormationSlot(1, (0.0, 0.0, 0.0)),
        FormationSlot(2, (-2.6, 1.5, 0.0)),
        FormationSlot(7, (-2.6, -1.5, 0.0)),
    )
    assert s.world == WorldReference(10.5, -20.25, 5.0)
    defaults = VehicleParamValues(mass_kg=1.1, motor_time_constant_s=0.03)
    assert s.vehicles == (
        VehicleSpec(1, (0.0, 2.0, 0.0), defaults, ()),
        VehicleSpec(
            2,
            (-2.0, 4.0, 0.0),
            dataclasses.replace(
                defaults, mass_kg=1.2, frame="quad_plus", inertia_kg_m2=(0.02, 0.02, 0.03)
            ),
            (
                CollisionRule(1, (0.0, 1.45, 0.0), enabled=False, active_from_s=3.0),
                CollisionRule(7, (0.0, 0.6, 0.0)),
            ),
        ),
        VehicleSpec(7, (-4.0, 1.0, 0.0), defaults, ()),
    )
    # the simulated plant: Table I with those values over it
    assert vehicle_params(s.vehicle(7)) == VehicleParams(**defaults.given())
    assert vehicle_params(s.vehicle(2)).frame == "quad_plus"
    assert s.disturbances == (
        DisturbanceSpec(2, "step", (0.0, -1.2, 0.0), 5.0, 9.5),
        DisturbanceSpec(7, "ramp", (0.5, 0.0, 0.0), 2.0, math.inf, ramp_s=1.5),
        DisturbanceSpec(1, "gust", (0.0, 0.3, 0.0), 0.0, 20.0, frequency_hz=0.5),
    )
    assert s.vehicle(7).start_enu_m == (-4.0, 1.0, 0.0)
    # ints given for floats are stored as floats
    w = s.world
    assert all(type(x) is float for x in (w.lat_deg, w.lon_deg, w.alt_m, *s.controller.r_min_enu_m))


def test_minimal_file_takes_documented_defaults() -> None:
    text = """
name = "min"
duration_s = 1
settle_time_s = 0
[[formation.slots]]
vehicle_id = 1
offset_m = [0, 0, 0]
[[vehicles]]
vehicle_id = 1
start_enu_m = [0, 0, 1]
"""
    s = loads_scenario(text, SRC)
    assert s.controller == MpcConfig() and s.world == WorldReference()
    assert (s.start, s.protection_radius_m, s.description, s.disturbances) == ("air", 0.3, "", ())
    assert vehicle_params(s.vehicles[0]) == VehicleParams() and s.vehicles[0].collision == ()


def test_load_scenario_reads_a_file(tmp_path: Path) -> None:
    path = tmp_path / "mine.toml"
    path.write_text(BASE)
    assert load_scenario(path).source == str(path)
    path.write_text(edit("horizon_n = 60", "horizon_n = 2"))
    with pytest.raises(ConfigError, match=re.escape(f"{path}: controller.horizon_n: ")):
        load_scenario(str(path))


def test_missing_file_is_a_config_error(tmp_path: Path) -> None:
    path = tmp_path / "nope.toml"
    with pytest.raises(ConfigError, match=re.escape(f"{path}: <file>: cannot read")):
        load_scenario(path)


def test_documented_example_loads_and_every_key_is_documented() -> None:
    doc = DOC.read_text()
    example = re.search(r"## A complete example\n\n```toml\n(.*?)```", doc, re.S)
    assert example is not None
    loads_scenario(example.group(1), "docs/scenarios.md")
    classes = (
        Scenario,
        MpcConfig,
        StructureTrajectory,
        FormationSlot,
        VehicleSpec,
        VehicleParams,
        CollisionRule,
        DisturbanceSpec,
        WorldReference,
    )
    keys = {f.name for c in classes for f in dataclasses.fields(c)} - {
        "source",
        "overrides",
        "formation",
    }
    keys |= {"vehicle_defaults", "trajectory", "slots"}
    undocumented = sorted(k for k in keys if not re.search(rf"\| `(\[+[\w.]*)?{k}\]*` \|", doc))
    assert undocumented == []


def test_documented_defaults_are_the_dataclass_defaults() -> None:
    """Every backticked default in docs/scenarios.md's tables equals the field's real default."""
    by_heading = {
        "Top level": (Scenario,),
        "`MpcConfig`": (MpcConfig,),
        "`Formation`": (StructureTrajectory, FormationSlot),
        "`VehicleSpec`": (VehicleSpec,),
        "`VehicleParams`": (VehicleParams,),
        "`CollisionRule`": (CollisionRule,),
        "`DisturbanceSpec`": (DisturbanceSpec,),
        "`WorldReference`": (WorldReference,),
    }
    classes: tuple[type, ...] = ()
    checked = 0
    for line in DOC.read_text().splitlines():
        if line.startswith("#"):
            classes = next((c for h, c in by_heading.items() if h in line), ())
            continue
        row = re.match(r"\| `(\w+)` \| [^|]* \| `([^`]+)` \|", line)
        if not row or not classes:
            continue
        key, literal = row.groups()
        (f,) = [f for c in classes for f in dataclasses.fields(c) if f.name == key]
        documented = tomllib.loads(f"v = {literal}")["v"]
        if isinstance(documented, dict):  # a table: its own rows are checked
            continue
        if isinstance(documented, list):
            documented = tuple(documented)
        assert documented == f.default, f"docs/scenarios.md: {key} = {literal}, code {f.default!r}"
        checked += 1
    assert checked >= 50
