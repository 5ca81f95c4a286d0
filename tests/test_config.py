"""Scenario files: the paper's files load, values round-trip, every bad-input rule is refused
with a message naming the file, the key and the rule, and no mutation escapes as a traceback."""

from __future__ import annotations

import dataclasses
import math
import re
import tomllib
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from mavformation.core.params import (
    CollisionRule,
    FormationSlot,
    MpcConfig,
    StructureTrajectory,
)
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

ROOT = Path(__file__).resolve().parents[1]
SCENARIOS = ROOT / "tools" / "scenarios"
DOC = ROOT / "docs" / "scenarios.md"
PAPER_FILES = (
    "paper_fig8",
    "paper_fig9a",
    "paper_fig9b",
    "paper_fig9b_paper_force",
    "paper_fig10",
    "paper_fig10_free",
    "paper_fig11",
    "paper_fig11_free",
)
SRC = "case.toml"

# A valid scenario that touches every table; the bad-input tests edit one line of it.
BASE = """\
name = "base"
description = "every table"
duration_s = 25.0
settle_time_s = 8
start = "ground"
protection_radius_m = 0.25

[controller]
horizon_n = 60
control_horizon_m = 4
phi_max_deg = 12.5
f_min_n = 2.0
f_max_n = 20.0
zero_axis_rule = "order"
reference_preview = false
r_min_enu_m = [-50, -50, 0]

[formation.trajectory]
origin_enu_m = [0.0, 2.0, 2.0]
speed_m_s = 0.5
yaw_rate_rad_s = 0.1

[[formation.slots]]
vehicle_id = 1
offset_m = [0.0, 0.0, 0.0]
[[formation.slots]]
vehicle_id = 2
offset_m = [-2.6, 1.5, 0.0]
[[formation.slots]]
vehicle_id = 7
offset_m = [-2.6, -1.5, 0.0]

[vehicle_defaults]
mass_kg = 1.1
motor_time_constant_s = 0.03

[world]
lat_deg = 10.5
lon_deg = -20.25
alt_m = 5

[[vehicles]]
vehicle_id = 1
start_enu_m = [0.0, 2.0, 0.0]

[[vehicles]]
vehicle_id = 2
start_enu_m = [-2.0, 4.0, 0.0]
[vehicles.params]
mass_kg = 1.2
frame = "quad_plus"
inertia_kg_m2 = [0.02, 0.02, 0.03]
[[vehicles.collision]]
neighbour_id = 1
d_m = [0.0, 1.45, 0.0]
enabled = false
active_from_s = 3.0
[[vehicles.collision]]
neighbour_id = 7
d_m = [0.0, 0.6, 0.0]

[[vehicles]]
vehicle_id = 7
start_enu_m = [-4.0, 1.0, 0.0]

[[disturbances]]
vehicle_id = 2
kind = "step"
force_enu_n = [0.0, -1.2, 0.0]
start_s = 5.0
end_s = 9.5

[[disturbances]]
vehicle_id = 7
kind = "ramp"
force_enu_n = [0.5, 0.0, 0]
start_s = 2.0
ramp_s = 1.5

[[disturbances]]
vehicle_id = 1
kind = "gust"
force_enu_n = [0.0, 0.3, 0.0]
start_s = 0.0
end_s = 20.0
frequency_hz = 0.5
"""


def edit(old: str, new: str, text: str = BASE, count: int = 1) -> str:
    """BASE with the ``count``-th occurrence of ``old`` replaced (asserting it exists)."""
    parts = text.split(old)
    assert len(parts) > count, f"{old!r} occurs fewer than {count} times"
    return old.join(parts[:count]) + new + old.join(parts[count:])


def refused(text: str) -> ConfigError:
    with pytest.raises(ConfigError) as info:
        loads_scenario(text, SRC)
    return info.value


def assert_refused(text: str, key: str, rule: str) -> None:
    err = refused(text)
    msg = str(err)
    assert msg.startswith(f"{SRC}: {key}: "), msg
    assert err.source == SRC and err.key == key, msg
    assert rule in err.rule, msg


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
    assert all(type(x) is float for x in (*s.world.__dict__.values(), *s.controller.r_min_enu_m))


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


# --- one test per bad-input rule -----------------------------------------------------------------


def test_bad_toml_gives_line_and_column() -> None:
    err = refused(edit('start = "ground"', "start = ground"))
    assert err.key == "line 5, column 9" and "invalid TOML" in err.rule, str(err)
    assert str(err).startswith(f"{SRC}: line 5, column 9: invalid TOML: ")
    err = refused(edit("[controller]", "[controller]\nhorizon_n = 1\nhorizon_n = 2"))
    assert "invalid TOML" in err.rule and err.key.startswith("line ")


@pytest.mark.parametrize(
    ("old", "new", "key"),
    [
        ('name = "base"', 'name = "base"\ncolour = 1', "colour"),
        ("horizon_n = 60", "horizon = 60", "controller.horizon"),
        ("speed_m_s = 0.5", "sped_m_s = 0.5", "formation.trajectory.sped_m_s"),
        (
            "[formation.trajectory]",
            "[formation.shape]\nx = 1\n[formation.trajectory]",
            "formation.shape",
        ),
        ("offset_m = [-2.6, 1.5, 0.0]", "offset = [-2.6, 1.5, 0.0]", "formation.slots[1].offset"),
        ("mass_kg = 1.1", "mass = 1.1", "vehicle_defaults.mass"),
        ("mass_kg = 1.2", "masss_kg = 1.2", "vehicles[1].params.masss_kg"),
        ("d_m = [0.0, 0.6, 0.0]", "dm = [0.0, 0.6, 0.0]", "vehicles[1].collision[1].dm"),
        ("vehicle_id = 7\nstart_enu_m", "id = 7\nvehicle_id = 7\nstart_enu_m", "vehicles[2].id"),
        ("ramp_s = 1.5", "ramp_s = 1.5\nramp_time_s = 2", "disturbances[1].ramp_time_s"),
        ("lat_deg = 10.5", "latitude_deg = 10.5", "world.latitude_deg"),
        ('name = "base"', 'name = "base"\nsource = "x"', "source"),  # filled in by the loader
    ],
)
def test_unknown_key_at_any_level(old: str, new: str, key: str) -> None:
    assert_refused(edit(old, new), key, "unknown key (allowed here: ")


@pytest.mark.parametrize(
    ("old", "key"),
    [
        ('name = "base"\n', "name"),
        ("duration_s = 25.0\n", "duration_s"),
        ("settle_time_s = 8\n", "settle_time_s"),
        ("vehicle_id = 1\nstart_enu_m = [0.0, 2.0, 0.0]\n", "vehicles[0].vehicle_id"),
        ("start_enu_m = [-2.0, 4.0, 0.0]\n", "vehicles[1].start_enu_m"),
        ("offset_m = [0.0, 0.0, 0.0]\n", "formation.slots[0].offset_m"),
        ("neighbour_id = 7\n", "vehicles[1].collision[1].neighbour_id"),
        ("d_m = [0.0, 0.6, 0.0]\n", "vehicles[1].collision[1].d_m"),
        ('kind = "step"\n', "disturbances[0].kind"),
        ("force_enu_n = [0.0, -1.2, 0.0]\n", "disturbances[0].force_enu_n"),
        ("start_s = 5.0\n", "disturbances[0].start_s"),
    ],
)
def test_missing_required_key(old: str, key: str) -> None:
    assert_refused(edit(old, ""), key, "missing required key")


def test_missing_tables() -> None:
    no_vehicles = re.sub(r"\[\[vehicles\]\].*?(?=\[\[disturbances\]\])", "", BASE, flags=re.S)
    assert_refused(no_vehicles, "vehicles", "missing required key")
    no_formation = re.sub(
        r"\[formation\.trajectory\].*?(?=\[vehicle_defaults\])", "", BASE, flags=re.S
    )
    assert_refused(no_formation, "formation", "missing required key")


@pytest.mark.parametrize(
    ("old", "new", "key", "rule"),
    [
        ("duration_s = 25.0", "duration_s = true", "duration_s", "must be a number, got boolean"),
        ("duration_s = 25.0", 'duration_s = "25"', "duration_s", "must be a number, got string"),
        ("horizon_n = 60", "horizon_n = 60.0", "controller.horizon_n", "must be an integer"),
        ("horizon_n = 60", "horizon_n = true", "controller.horizon_n", "must be an integer"),
        ("enabled = false", 'enabled = "no"', "vehicles[1].collision[0].enabled", "boolean"),
        ("enabled = false", "enabled = 0", "vehicles[1].collision[0].enabled", "boolean"),
        ('name = "base"', "name = 3", "name", "must be a string"),
        ('start = "ground"', 'start = "sky"', "start", "must be one of 'air', 'ground'"),
        ('kind = "step"', 'kind = "pulse"', "disturbances[0].kind", "must be one of"),
        ('frame = "quad_plus"', 'frame = "hexa"', "vehicles[1].params.frame", "must be one of"),
        (
            "start_enu_m = [0.0, 2.0, 0.0]",
            "start_enu_m = [0.0, 2.0]",
            "vehicles[0].start_enu_m",
            "must be an array of 3 numbers, got 2 items",
        ),
        (
            "start_enu_m = [0.0, 2.0, 0.0]",
            "start_enu_m = 2.0",
            "vehicles[0].start_enu_m",
            "must be an array of 3 numbers, got float",
        ),
        (
            "d_m = [0.0, 1.45, 0.0]",
            'd_m = [0.0, "1.45", 0.0]',
            "vehicles[1].collision[0].d_m[1]",
            "must be a number, got string",
        ),
        (
            "d_m = [0.0, 1.45, 0.0]",
            "d_m = [0.0, false, 0.0]",
            "vehicles[1].collision[0].d_m[1]",
            "must be a number, got boolean",
        ),
        (
            "alt_m = 5",
            "alt_m = 1979-05-27T07:32:00Z",
            "world.alt_m",
            "must be a number, got datetime",
        ),
        ("alt_m = 5", "alt_m = 07:32:00", "world.alt_m", "must be a number, got time"),
        (
            "[[formation.slots]]\nvehicle_id = 1",
            "[formation.slots]\nvehicle_id = 1",
            "formation.slots",
            "must be an array",
        ),
    ],
)
def test_wrong_type(old: str, new: str, key: str, rule: str) -> None:
    text = edit(old, new)
    if new.startswith("[formation.slots]"):  # keep the file valid TOML: drop the other slots
        text = re.sub(r"\[\[formation\.slots\]\].*?(?=\[vehicle_defaults\])", "", text, flags=re.S)
    assert_refused(text, key, rule)


@pytest.mark.parametrize(
    ("block", "key"),
    [
        ("[world]\nlat_deg = 10.5\nlon_deg = -20.25\nalt_m = 5\n", "world"),
        ("[vehicle_defaults]\nmass_kg = 1.1\nmotor_time_constant_s = 0.03\n", "vehicle_defaults"),
        (
            "[formation.trajectory]\norigin_enu_m = [0.0, 2.0, 2.0]\nspeed_m_s = 0.5\n"
            "yaw_rate_rad_s = 0.1\n",
            "formation.trajectory",
        ),
    ],
)
def test_table_of_wrong_type(block: str, key: str) -> None:
    *parent, name = key.split(".")
    text = edit(block, "")
    if parent:  # formation.trajectory: a value inside the [formation] table
        text = edit(
            "[[formation.slots]]", f"[formation]\n{name} = [1]\n\n[[formation.slots]]", text
        )
    else:
        text = f"{name} = [1]\n" + text
    assert_refused(text, key, "must be a table, got array")


def test_vehicle_params_of_wrong_type() -> None:
    block = '[vehicles.params]\nmass_kg = 1.2\nframe = "quad_plus"\n'
    block += "inertia_kg_m2 = [0.02, 0.02, 0.03]\n"
    text = edit(block, "params = 1\n")
    assert_refused(text, "vehicles[1].params", "must be a table, got integer 1")


def test_vehicles_must_be_an_array_of_tables() -> None:
    text = "vehicles = [1, 2]\n" + re.sub(
        r"\[\[vehicles\]\].*?(?=\[\[disturbances\]\])", "", BASE, flags=re.S
    )
    assert_refused(text, "vehicles", "must be an array of tables ([[vehicles]])")
    assert_refused(text.replace("vehicles = [1, 2]", "vehicles = []"), "vehicles", "at least one")


def test_int_accepted_for_float() -> None:
    s = loads_scenario(edit("duration_s = 25.0", "duration_s = 25"), SRC)
    assert s.duration_s == 25.0 and type(s.duration_s) is float


def test_n_less_than_m() -> None:
    assert_refused(edit("horizon_n = 60", "horizon_n = 3"), "controller.horizon_n", "(N >= M)")


@pytest.mark.parametrize("phi", ["0", "0.0", "90", "90.5", "-5", "180"])
def test_phi_max_outside_0_90(phi: str) -> None:
    text = edit("phi_max_deg = 12.5", f"phi_max_deg = {phi}")
    assert_refused(text, "controller.phi_max_deg", "must be in (0, 90) deg")


@pytest.mark.parametrize("f_min", ["20.0", "25"])
def test_f_min_not_below_f_max(f_min: str) -> None:
    assert_refused(
        edit("f_min_n = 2.0", f"f_min_n = {f_min}"), "controller.f_min_n", "must be < f_max_n"
    )


@pytest.mark.parametrize(
    ("old", "new", "key", "rule"),
    [
        ("horizon_n = 60", "horizon_n = 60\nrho = -1", "controller.rho", "must be >= 0"),
        ("horizon_n = 60", "horizon_n = 60\npyramid_faces = 2", "controller.pyramid_faces", ">= 3"),
        (
            "r_min_enu_m = [-50, -50, 0]",
            "r_min_enu_m = [-50, 5000, 0]",
            "controller.r_min_enu_m",
            "must be < r_max_enu_m",
        ),
        ("f_max_n = 20.0", "f_max_n = 10.0", "controller.f_max_n", "cannot hover"),
        ("speed_m_s = 0.5", "speed_m_s = -0.5", "formation.trajectory.speed_m_s", "must be >= 0"),
        (
            "vehicle_id = 7\noffset_m",
            "vehicle_id = 0\noffset_m",
            "formation.slots[2].vehicle_id",
            "must be >= 1",
        ),
        (
            "vehicle_id = 7\noffset_m",
            "vehicle_id = 2\noffset_m",
            "formation.slots",
            "duplicate vehicle ids",
        ),
        (
            "d_m = [0.0, 1.45, 0.0]",
            "d_m = [0.0, -1.45, 0.0]",
            "vehicles[1].collision[0].d_m",
            "must be >= 0",
        ),
        ("mass_kg = 1.2", "mass_kg = -1.2", "vehicles[1].params.mass_kg", "must be > 0"),
        (
            "inertia_kg_m2 = [0.02, 0.02, 0.03]",
            "inertia_kg_m2 = [0.02, 0, 0.03]",
            "vehicles[1].params.inertia_kg_m2",
            "element 1 must be > 0",
        ),
        (
            "mass_kg = 1.2",
            "mass_kg = 1.2\nphysics_dt_s = 0.05",
            "vehicles[1].params.physics_dt_s",
            "(0, 0.02]",
        ),
        (
            "mass_kg = 1.2",
            "mass_kg = 1.2\nrotor_speed_max_rad_s = 100",
            "vehicles[1].params.rotor_speed_max_rad_s",
            "hover impossible",
        ),
        ("lat_deg = 10.5", "lat_deg = 91", "world.lat_deg", "must be in [-90, 90]"),
        ("lon_deg = -20.25", "lon_deg = 180.5", "world.lon_deg", "must be in [-180, 180]"),
        ('name = "base"', 'name = "  "', "name", "must not be empty"),
        ("protection_radius_m = 0.25", "protection_radius_m = 0", "protection_radius_m", "> 0"),
        (
            "vehicle_id = 7\nstart_enu_m",
            "vehicle_id = 255\nstart_enu_m",
            "vehicles[2].vehicle_id",
            "must be in [1, 254] (it is the MAVLink system id)",
        ),
    ],
)
def test_dataclass_rules_map_to_key_paths(old: str, new: str, key: str, rule: str) -> None:
    assert_refused(edit(old, new), key, rule)


def test_vehicle_default_errors_name_the_defaults_table() -> None:
    text = edit("mass_kg = 1.1", "mass_kg = 0")
    assert_refused(text, "vehicle_defaults.mass_kg (merged into vehicles[0].params)", "must be > 0")
    text = edit("motor_time_constant_s = 0.03", "motor_time_constant_s = 2")  # vehicle 2 overrides
    assert_refused(
        text,
        "vehicle_defaults.motor_time_constant_s (merged into vehicles[0].params)",
        "must be <= 1 s",
    )
    # A vehicle's own value wins over a bad default, and is not blamed on the defaults.
    own = edit("mass_kg = 1.2", "mass_kg = 1.2\nmotor_time_constant_s = 0.01")
    bad_default_overridden = re.sub(
        r"(\[vehicle_defaults\]\n)mass_kg = 1.1", r"\1mass_kg = 1.1", own
    )
    assert (
        loads_scenario(bad_default_overridden, SRC).vehicles[1].params.motor_time_constant_s == 0.01
    )


def test_duplicate_vehicle_ids() -> None:
    text = edit("vehicle_id = 7\nstart_enu_m", "vehicle_id = 2\nstart_enu_m")
    assert_refused(text, "vehicles[2].vehicle_id", "duplicate vehicle id 2 (also vehicles[1])")


def test_slot_naming_unknown_vehicle() -> None:
    text = edit("vehicle_id = 7\noffset_m", "vehicle_id = 9\noffset_m")
    assert_refused(
        text, "formation.slots[2].vehicle_id", "names unknown vehicle 9 (vehicles are: 1, 2, 7)"
    )


def test_collision_neighbour_unknown() -> None:
    text = edit("neighbour_id = 7", "neighbour_id = 8")
    assert_refused(text, "vehicles[1].collision[1].neighbour_id", "names unknown vehicle 8")


def test_disturbance_on_unknown_vehicle() -> None:
    text = edit("vehicle_id = 7\nkind", "vehicle_id = 3\nkind")
    assert_refused(text, "disturbances[1].vehicle_id", "names unknown vehicle 3")


def test_vehicle_without_slot() -> None:
    text = edit("[[formation.slots]]\nvehicle_id = 7\noffset_m = [-2.6, -1.5, 0.0]\n", "")
    assert_refused(text, "vehicles[2].vehicle_id", "vehicle 7 has no formation slot")


def test_collision_rule_against_itself() -> None:
    text = edit("neighbour_id = 1", "neighbour_id = 2")
    assert_refused(
        text,
        "vehicles[1].collision[0].neighbour_id",
        "cannot have a collision rule against itself (vehicle 2)",
    )


def test_two_rules_against_one_neighbour() -> None:
    text = edit("neighbour_id = 1", "neighbour_id = 7")
    assert_refused(
        text, "vehicles[1].collision[1].neighbour_id", "duplicate rule against neighbour 7"
    )


def test_starts_inside_each_others_protection_spheres() -> None:
    text = edit("start_enu_m = [-4.0, 1.0, 0.0]", "start_enu_m = [0.3, 2.0, 0.2]")
    assert_refused(
        text,
        "vehicles[2].start_enu_m",
        "vehicles 1 and 7 start 0.361 m apart, inside each other's protection spheres "
        "(must be >= 2 * protection_radius_m = 0.5 m)",
    )
    exactly_2l = edit("start_enu_m = [-4.0, 1.0, 0.0]", "start_enu_m = [0.5, 2.0, 0.0]")
    loads_scenario(exactly_2l, SRC)


def test_collision_distance_below_two_protection_radii() -> None:
    text = edit("d_m = [0.0, 0.6, 0.0]", "d_m = [0.0, 0.4, 0.0]")
    assert_refused(text, "vehicles[1].collision[1].d_m", ">= 2 * protection_radius_m = 0.5 m")


def test_rule_broken_at_start_needs_a_later_activation() -> None:
    text = edit("d_m = [0.0, 0.6, 0.0]", "d_m = [0.0, 3.5, 0.0]")  # starts are 3 m apart in y
    assert_refused(
        text,
        "vehicles[1].collision[1].active_from_s",
        "vehicles 2 and 7 start 3.000 m apart along y, inside d_m[1] = 3.5 m",
    )
    later = edit("d_m = [0.0, 0.6, 0.0]", "d_m = [0.0, 3.5, 0.0]\nactive_from_s = 4.0")
    assert loads_scenario(later, SRC).vehicles[1].collision[1].active_from_s == 4.0


def test_start_outside_position_box() -> None:
    text = edit("start_enu_m = [0.0, 2.0, 0.0]", "start_enu_m = [0.0, -60.0, 0.0]")
    assert_refused(text, "vehicles[0].start_enu_m", "outside the position box")


@pytest.mark.parametrize("value", ["0", "0.0", "-1", "-0.0"])
def test_duration_not_positive(value: str) -> None:
    assert_refused(
        edit("duration_s = 25.0", f"duration_s = {value}"), "duration_s", "must be finite and > 0"
    )


@pytest.mark.parametrize("value", ["-0.1", "25", "25.0", "30"])
def test_settle_time_outside_duration(value: str) -> None:
    text = edit("settle_time_s = 8", f"settle_time_s = {value}")
    assert_refused(text, "settle_time_s", "must be in [0, duration_s) = [0, 25.0) s")


@pytest.mark.parametrize("value", ["nan", "inf", "-inf", "+inf", "1e400"])
@pytest.mark.parametrize(
    ("old", "key"),
    [
        ("duration_s = 25.0", "duration_s"),
        ("phi_max_deg = 12.5", "controller.phi_max_deg"),
        ("mass_kg = 1.2", "vehicles[1].params.mass_kg"),
        ("end_s = 9.5", "disturbances[0].end_s"),  # even end_s: omit it for "never ends"
        ("alt_m = 5", "world.alt_m"),
    ],
)
def test_non_finite_numbers(value: str, old: str, key: str) -> None:
    name = old.split(" = ")[0]
    assert_refused(edit(old, f"{name} = {value}"), key, "must be finite")


def test_non_finite_array_component_and_huge_integer() -> None:
    text = edit("start_enu_m = [-2.0, 4.0, 0.0]", "start_enu_m = [-2.0, nan, 0.0]")
    assert_refused(text, "vehicles[1].start_enu_m[1]", "must be finite")
    text = edit("alt_m = 5", "alt_m = " + "9" * 400)
    assert_refused(text, "world.alt_m", "too large for a float")


def test_ramp_without_ramp_s() -> None:
    assert_refused(
        edit("ramp_s = 1.5\n", ""), "disturbances[1].ramp_s", "required for kind = 'ramp'"
    )


def test_gust_without_frequency() -> None:
    text = edit("frequency_hz = 0.5\n", "")
    assert_refused(text, "disturbances[2].frequency_hz", "required for kind = 'gust'")


@pytest.mark.parametrize(
    ("old", "new", "key", "rule"),
    [
        (
            "end_s = 9.5",
            "end_s = 9.5\nramp_s = 1",
            "disturbances[0].ramp_s",
            "only allowed for kind = 'ramp'",
        ),
        (
            "end_s = 9.5",
            "end_s = 9.5\nfrequency_hz = 1",
            "disturbances[0].frequency_hz",
            "only allowed",
        ),
        ("ramp_s = 1.5", "ramp_s = 0", "disturbances[1].ramp_s", "must be finite and > 0"),
        ("frequency_hz = 0.5", "frequency_hz = -2", "disturbances[2].frequency_hz", "> 0"),
        ("start_s = 5.0", "start_s = -1.0", "disturbances[0].start_s", "must be finite and >= 0"),
        ("start_s = 2.0", "start_s = 30", "disturbances[1].start_s", "must be < duration_s"),
        ("vehicle_id = 2\nkind", "vehicle_id = 0\nkind", "disturbances[0].vehicle_id", "[1, 254]"),
    ],
)
def test_other_disturbance_rules(old: str, new: str, key: str, rule: str) -> None:
    assert_refused(edit(old, new), key, rule)


@pytest.mark.parametrize("end", ["5.0", "4", "-1"])
def test_end_not_after_start(end: str) -> None:
    assert_refused(
        edit("end_s = 9.5", f"end_s = {end}"), "disturbances[0].end_s", "must be > start_s (5.0 s)"
    )


# --- property: any mutation loads or is a ConfigError ---------------------------------------------

LINES = BASE.splitlines()
KEYS = sorted(set(re.findall(r"^(\w+) =", BASE, re.M)) | {"vehicle_defaults", "params", "x"})
TOML_VALUES = st.one_of(
    st.integers(min_value=-(10**30), max_value=10**30).map(str),
    st.floats(allow_nan=True, allow_infinity=True).map(
        lambda f: (
            "nan" if math.isnan(f) else ("inf" if f > 0 else "-inf") if math.isinf(f) else repr(f)
        )
    ),
    st.sampled_from(
        [
            "true",
            "false",
            '"air"',
            '"gust"',
            '"quad_x"',
            '""',
            "[]",
            "[1, 2]",
            "[0, 0, 0]",
            "[1.0, 2.0, 3.0, 4.0]",
            '["a", 1, 2]',
            "[[1, 2, 3]]",
            "{}",
            "{ a = 1 }",
            "{ vehicle_id = 1 }",
            "1979-05-27",
            "07:32:00",
            "1979-05-27T07:32:00Z",
            "9" * 400,
            "0",
            "-0.0",
            "1e-300",
            "255",
            "[0, 0.6, 0]",
        ]
    ),
    st.text(max_size=8).map(lambda s: '"' + s.replace("\\", "").replace('"', "") + '"'),
)


@st.composite
def mutated(draw: st.DrawFn) -> str:
    lines = list(LINES)
    for _ in range(draw(st.integers(1, 3))):
        i = draw(st.integers(0, len(lines) - 1))
        op = draw(
            st.sampled_from(["value", "value", "delete", "duplicate", "insert", "char", "move"])
        )
        if op == "value" and " = " in lines[i]:
            lines[i] = lines[i].split(" = ")[0] + " = " + draw(TOML_VALUES)
        elif op == "delete":
            del lines[i]
        elif op == "duplicate":
            lines.insert(i, lines[i])
        elif op == "insert":
            lines.insert(i, f"{draw(st.sampled_from(KEYS))} = {draw(TOML_VALUES)}")
        elif op == "char" and lines[i]:
            j = draw(st.integers(0, len(lines[i]) - 1))
            c = draw(st.sampled_from(list('[]{}=".,#0-9a_ \n')))
            lines[i] = lines[i][:j] + c + lines[i][j + 1 :]
        elif op == "move":
            lines.insert(draw(st.integers(0, len(lines))), lines.pop(i))
        if not lines:
            lines = [""]
    return "\n".join(lines) + "\n"


@settings(max_examples=400, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(mutated())
def test_mutations_load_or_raise_config_error(text: str) -> None:
    try:
        s = loads_scenario(text, SRC)
    except ConfigError as err:
        assert str(err).startswith(f"{SRC}: ") and err.key and err.rule
    else:
        assert isinstance(s, Scenario)


# --- --set KEY=VALUE overrides and the run directory's copy -----------------------------------


@pytest.mark.parametrize("path", sorted(SCENARIOS.glob("*.toml")), ids=lambda p: p.stem)
def test_the_toml_writer_round_trips_every_scenario_file(path: Path) -> None:
    import tomli_w  # what writes the run directory's scenario.toml (config.effective_toml)

    doc = tomllib.loads(path.read_text())
    assert tomllib.loads(tomli_w.dumps(doc)) == doc


def test_set_overrides_values_and_the_copy_is_the_scenario_as_flown(tmp_path: Path) -> None:
    from mavformation.scenario.load import write_scenario_copy

    fig10 = SCENARIOS / "paper_fig10.toml"
    sets = ("controller.neighbour_prediction=constant_velocity", "duration_s=12.5",
            "formation.trajectory.speed_m_s=0.25", 'controller.solver="daqp"')  # fmt: skip
    sc = load_scenario(fig10, sets)
    base = load_scenario(fig10)
    assert sc.controller.neighbour_prediction == "constant_velocity"
    assert sc.controller.solver == "daqp" and sc.duration_s == 12.5
    assert sc.formation.trajectory.speed_m_s == 0.25
    assert sc.vehicles == base.vehicles and sc.disturbances == base.disturbances
    assert sc.source == str(fig10) and sc.overrides == sets
    assert write_scenario_copy(sc, tmp_path / "scenario.toml")
    copy = load_scenario(tmp_path / "scenario.toml")
    assert dataclasses.replace(copy, source=sc.source, overrides=sets) == sc
    assert (tmp_path / "scenario.toml").read_text().startswith("# paper_fig10.toml with --set")
    assert write_scenario_copy(base, tmp_path / "plain.toml")  # no --set: the file verbatim
    assert (tmp_path / "plain.toml").read_text() == fig10.read_text()


@pytest.mark.parametrize(
    ("item", "message"),
    [
        ("controller.neighbour_prediction=sideways",
         "(with --set controller.neighbour_prediction=sideways): controller.neighbour_prediction: "
         "must be one of"),
        ("controller.bogus=1", "controller.bogus: unknown key"),
        ("vehicles.ts=1", "--set: vehicles.ts: vehicles is an array of tables: edit the file"),
        ("controller=1", "--set: controller: is a table or array of tables"),
        ("duration_s", "--set: duration_s: must be KEY=VALUE"),
        ('controller.solver="daqp', "--set: controller.solver: not a TOML value"),
        ("controller.eta=-1", "controller.eta: "),
    ],
)  # fmt: skip
def test_a_bad_set_item_names_the_key_and_the_rule(item: str, message: str) -> None:
    with pytest.raises(ConfigError, match=re.escape(message)):
        load_scenario(SCENARIOS / "paper_fig10.toml", [item])


def test_the_cli_refuses_a_bad_set_before_starting_anything(tmp_path: Path) -> None:
    import subprocess
    import sys

    out = tmp_path / "run"
    for sub in (["scenario", "run"], ["swarm"]):
        p = subprocess.run(
            [sys.executable, "-m", "mavformation.cli", *sub, str(SCENARIOS / "paper_fig10.toml"),
             "--out", str(out), "--set", "controller.horizon_n=0"],
            capture_output=True, text=True, timeout=60,
        )  # fmt: skip
        assert p.returncode == 2, p.stderr
        assert "controller.horizon_n" in p.stderr and "--set" in p.stderr
        assert not out.exists()
