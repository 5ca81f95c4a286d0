"""Scenario text for the loader's tests: BASE (a valid file touching every table), one-line
edits of it, and the check that a refusal names the file, the key and the rule."""

from __future__ import annotations

from pathlib import Path

import pytest

from mavformation.scenario.load import ConfigError, loads_scenario

ROOT = Path(__file__).resolve().parents[2]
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
