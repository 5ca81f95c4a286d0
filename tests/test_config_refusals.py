"""Scenario files: every syntax, key and type rule is refused with a message naming the file, the
key and the rule."""

from __future__ import annotations

import re

import pytest

from mavformation.scenario.load import loads_scenario
from tests.support.scenario_text import BASE, SRC, assert_refused, edit, refused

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
