"""[[legs]] in scenario files: loaded, refused with file, key and rule (docs/scenarios.md)."""

from __future__ import annotations

import pytest

from mavformation.scenario.load import ConfigError, loads_scenario

HEAD = """
name = "legs"
duration_s = 30.0
settle_time_s = 5.0
[formation.trajectory]
origin_enu_m = [0.0, 0.0, 2.0]
[[vehicles]]
vehicle_id = 1
start_enu_m = [0.0, 0.0, 2.0]
[[vehicles]]
vehicle_id = 2
start_enu_m = [0.0, 1.5, 2.0]
"""
LEG0 = """
[[legs]]
name = "abreast"
slots = [{vehicle_id = 1, offset_m = [0.0, 0.0, 0.0]}, {vehicle_id = 2, offset_m = [0.0, 1.5, 0.0]}]
"""
COLUMN = """
[[legs]]
name = "column"
start = "at_time"
start_s = 8.0
slots = [
    {vehicle_id = 1, offset_m = [0.0, 0.0, 0.0]},
    {vehicle_id = 2, offset_m = [-1.5, 0.0, 0.0]},
]
"""
SETTLED = """
[[legs]]
name = "swapped"
start = "when_settled"
settle_tolerance_m = 0.1
settle_hold_s = 1.0
slots = [
    {vehicle_id = 1, offset_m = [0.0, 0.0, 0.0]},
    {vehicle_id = 2, offset_m = [0.0, -1.5, 0.0]},
]
"""


def refusal(text: str) -> str:
    with pytest.raises(ConfigError) as err:
        loads_scenario(text, "legs.toml")
    return str(err.value)


def test_legs_load_and_the_first_gives_the_formation_slots() -> None:
    hover = "[legs.trajectory]\nspeed_m_s = 0.0\n"
    sc = loads_scenario(HEAD + LEG0 + COLUMN + SETTLED + hover, "x")
    assert [leg.name for leg in sc.legs] == ["abreast", "column", "swapped"]
    assert sc.formation.slots == sc.legs[0].slots
    assert sc.legs[2].trajectory is not None and sc.legs[2].trajectory.speed_m_s == 0.0
    assert sc.legs[1].start_s == 8.0 and sc.legs[2].settle_hold_s == 1.0


def test_a_scenario_without_legs_has_none() -> None:
    slots = (
        "\n[[formation.slots]]\nvehicle_id = 1\noffset_m = [0.0, 0.0, 0.0]\n"
        "[[formation.slots]]\nvehicle_id = 2\noffset_m = [0.0, 1.5, 0.0]\n"
    )
    assert loads_scenario(HEAD + slots, "x").legs == ()


@pytest.mark.parametrize(
    ("text", "message"),
    [
        (LEG0 + COLUMN.replace('{vehicle_id = 2, offset_m = [-1.5, 0.0, 0.0]},', ""),
         "legs.toml: legs[1].slots: every vehicle needs a slot in every leg; missing vehicle(s) 2"),
        (LEG0 + COLUMN + COLUMN.replace("column", "again"),
         "legs.toml: legs[2].start_s: leg start times must increase, got 8.0 s after 8.0 s"),
        (LEG0 + SETTLED + COLUMN,
         'legs.toml: legs[2].start: an "at_time" leg cannot follow a "when_settled" one'),
        (LEG0 + COLUMN.replace("start_s = 8.0", "start_s = 30.0"),
         "legs.toml: legs[1].start_s: must be < duration_s (30.0 s), got 30.0"),
        (LEG0 + COLUMN.replace("start_s = 8.0\n", ""),
         'legs.toml: legs[1].start_s: required with start = "at_time"'),
        (LEG0 + SETTLED.replace("settle_hold_s = 1.0\n", ""),
         'legs.toml: legs[1].settle_hold_s: required with start = "when_settled"'),
        (LEG0 + COLUMN.replace("start_s = 8.0", "start_s = 8.0\nsettle_hold_s = 1.0"),
         'legs.toml: legs[1].settle_hold_s: only allowed with start = "when_settled"'),
        (LEG0 + COLUMN.replace("start_s = 8.0", "start_s = 8.0\nramp_s = 0.0"),
         "legs.toml: legs[1].ramp_s: must be finite and > 0 s"),
        (LEG0 + COLUMN.replace("vehicle_id = 2, offset_m = [-1.5", "vehicle_id = 7, offset_m = [0"),
         "legs.toml: legs[1].slots[1].vehicle_id: names unknown vehicle 7 (vehicles are: 1, 2)"),
        (LEG0 + COLUMN.replace("vehicle_id = 2, offset_m = [-1.5", "vehicle_id = 1, offset_m = [0"),
         "legs.toml: legs[1].slots[1].vehicle_id: duplicate slot for vehicle 1 (also slots[0])"),
        (LEG0 + COLUMN.replace('start = "at_time"', 'start = "later"'),
         "legs.toml: legs[1].start: must be one of 'at_time', 'when_settled', got 'later'"),
        (LEG0 + COLUMN.replace("name = \"column\"", "name = \"column\"\nspeed_m_s = 1.0"),
         "legs.toml: legs[1].speed_m_s: unknown key"),
        (LEG0.replace('name = "abreast"', 'name = "abreast"\nstart_s = 2.0'),
         "legs.toml: legs[0].start: the first leg starts at t = 0"),
        (LEG0 + "[legs.trajectory]\nspeed_m_s = -1.0\n",
         "legs.toml: legs[0].trajectory.speed_m_s: must be >= 0, got -1.0"),
        ("\n[[formation.slots]]\nvehicle_id = 1\noffset_m = [0.0, 0.0, 0.0]\n" + LEG0,
         "legs.toml: formation.slots: give the slots in [[legs]] when the scenario has legs"),
    ],
)  # fmt: skip
def test_bad_legs_are_refused_with_file_key_and_rule(text: str, message: str) -> None:
    assert refusal(HEAD + text).startswith(message)
