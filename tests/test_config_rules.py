"""Scenario files: every value rule of the dataclasses and every rule that spans tables (ids,
starts, collision rules, disturbances) is refused naming the file, the key and the rule."""

from __future__ import annotations

import re

import pytest

from mavformation.scenario.load import loads_scenario
from tests.support.scenario_text import SRC, assert_refused, edit

# --- value and cross-table rules ------------------------------------------------------------------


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
            "vehicle_id = 65536\nstart_enu_m",
            "vehicles[2].vehicle_id",
            "must be in [1, 65535]",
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
        ("vehicle_id = 2\nkind", "vehicle_id = 0\nkind", "disturbances[0].vehicle_id", "65535]"),
    ],
)
def test_other_disturbance_rules(old: str, new: str, key: str, rule: str) -> None:
    assert_refused(edit(old, new), key, rule)


@pytest.mark.parametrize("end", ["5.0", "4", "-1"])
def test_end_not_after_start(end: str) -> None:
    assert_refused(
        edit("end_s = 9.5", f"end_s = {end}"), "disturbances[0].end_s", "must be > start_s (5.0 s)"
    )
