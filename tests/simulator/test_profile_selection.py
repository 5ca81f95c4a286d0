"""Choosing a profile: the scenario's ``profile`` key ([vehicle_defaults] and per vehicle), the
spec file's, ``sim-vehicles --profile``; refusals in the file/key/rule style; the offline runner
and the swarm's spec both honour it; the vehicle advertises the profile's parameters."""

from __future__ import annotations

import copy
import dataclasses
import json
import time
from pathlib import Path
from typing import Any

import pytest

from mavformation.launch.swarm import vehicle_spec
from mavformation.scenario.airframes import vehicle_params
from mavformation.scenario.load import ConfigError, loads_scenario
from mavformation.scenario.offline import InMemoryVehicleLink
from sim_vehicles import cli
from sim_vehicles.physics.fleet import profile_airframe
from sim_vehicles.physics.inner_loops import ArduCopterInnerLoop, Px4InnerLoop
from sim_vehicles.physics.params import VehicleParams
from sim_vehicles.physics.profiles import get_profile
from sim_vehicles.spec import SpecError, load_spec, parse_spec
from sim_vehicles.vehicle import SimVehicle

SRC = "case.toml"
BASE = """\
name = "profiles"
duration_s = 1.0
settle_time_s = 0.5

[formation.trajectory]
origin_enu_m = [0.0, 2.0, 2.0]
speed_m_s = 0.0

[[formation.slots]]
vehicle_id = 1
offset_m = [0.0, 0.0, 0.0]
[[formation.slots]]
vehicle_id = 2
offset_m = [0.0, 3.0, 0.0]

[vehicle_defaults]
DEFAULTS

[[vehicles]]
vehicle_id = 1
start_enu_m = [0.0, 2.0, 2.0]
V1

[[vehicles]]
vehicle_id = 2
start_enu_m = [0.0, 5.0, 2.0]
"""


def scenario(defaults: str = "", v1: str = "") -> Any:
    return loads_scenario(BASE.replace("DEFAULTS", defaults).replace("V1", v1), SRC)


def refused(defaults: str = "", v1: str = "") -> ConfigError:
    with pytest.raises(ConfigError) as info:
        scenario(defaults, v1)
    return info.value


def test_default_profile_is_ideal_with_todays_params() -> None:
    sc = scenario()
    assert [v.profile for v in sc.vehicles] == ["ideal", "ideal"]
    assert all(vehicle_params(v) == VehicleParams() for v in sc.vehicles)


def test_vehicle_profile_over_defaults_and_params_over_profile() -> None:
    sc = scenario('profile = "arducopter"', 'profile = "px4"\n[vehicles.params]\nmass_kg = 1.2')
    v1, v2 = sc.vehicles
    assert (v1.profile, v2.profile) == ("px4", "arducopter")
    assert vehicle_params(v1) == dataclasses.replace(get_profile("px4").airframe, mass_kg=1.2)
    assert vehicle_params(v2) == get_profile("arducopter").airframe
    # [vehicle_defaults] params sit over the profile's airframe too
    sc = scenario('profile = "px4"\nlinear_drag_n_s_m = 0.5')
    assert vehicle_params(sc.vehicles[0]) == dataclasses.replace(
        get_profile("px4").airframe, linear_drag_n_s_m=0.5
    )


@pytest.mark.parametrize(
    ("defaults", "v1", "key", "rule"),
    [
        ('profile = "px5"', "", "vehicle_defaults.profile", "must be one of 'ideal', 'px4'"),
        ("profile = 4", "", "vehicle_defaults.profile", "must be one of"),
        ("", 'profile = "PX4"', "vehicles[0].profile", "got 'PX4'"),
        ("", "profile = true", "vehicles[0].profile", "must be one of"),
        ("", "[vehicles.params]\nprofile = 'px4'", "vehicles[0].params.profile", "unknown key"),
        (
            'profile = "px4"\nframe = "quad_plus"',
            "",
            "vehicle_defaults.frame (merged into vehicles[0].params)",
            "the px4 profile flies quad_x only",
        ),
        (
            "",
            'profile = "arducopter"\n[vehicles.params]\nframe = "quad_plus"',
            "vehicles[0].params.frame",
            "the arducopter profile flies quad_x only",
        ),
    ],
)
def test_bad_profile_is_refused_with_file_key_and_rule(
    defaults: str, v1: str, key: str, rule: str
) -> None:
    err = refused(defaults, v1)
    assert err.source == SRC and err.key == key and rule in err.rule, str(err)


def test_set_override_selects_the_profile() -> None:
    text = BASE.replace("DEFAULTS", "").replace("V1", "")
    sc = loads_scenario(text, SRC, ["vehicle_defaults.profile=px4"])
    assert [v.profile for v in sc.vehicles] == ["px4", "px4"]


def test_offline_link_learns_the_advertised_hover_thrust() -> None:
    """The offline runner's agent learns max thrust from what the vehicle would advertise:
    PX4's MPC_THR_HOVER 0.5 (not SIH's true 0.4905), so it scales as on PX4 SIH."""
    for name, hover in (("ideal", VehicleParams().hover_thrust_norm), ("px4", 0.5)):
        p = get_profile(name).airframe
        link = InMemoryVehicleLink(profile_airframe(name, p, (0, 0, -2)), 1.0, 9.81, 0.02)
        assert link.max_thrust_n == pytest.approx(9.81 / hover, rel=1e-6), name


def test_swarm_spec_carries_the_profile_and_sim_vehicles_flies_it() -> None:
    sc = scenario('profile = "px4"', 'profile = "arducopter"')
    doc = vehicle_spec(sc, 3.0)
    assert [v["profile"] for v in doc["vehicles"]] == ["arducopter", "px4"]
    spec = parse_spec(json.loads(json.dumps(doc)), "vehicles.json")
    assert [v.profile for v in spec.vehicles] == ["arducopter", "px4"]
    assert [v.params for v in spec.vehicles] == [vehicle_params(v) for v in sc.vehicles]


SPEC: dict[str, Any] = {
    "version": 1,
    "world": {"lat_deg": -23.2108, "lon_deg": -45.8761, "alt_m": 600.0},
    "vehicles": [
        {"sysid": 1, "start_ned_m": [0.0, 0.0, -2.0], "profile": "px4"},
        {"sysid": 2, "start_ned_m": [0.0, 3.0, -2.0], "params": {"mass_kg": 1.5}},
    ],
}


def _write(tmp_path: Path, data: dict[str, Any]) -> Path:
    p = tmp_path / "vehicles.json"
    p.write_text(json.dumps(data))
    return p


def test_spec_profile_and_cli_default(tmp_path: Path) -> None:
    path = _write(tmp_path, SPEC)
    a, b = load_spec(path).vehicles
    assert (a.profile, b.profile) == ("px4", "ideal")
    assert a.params == get_profile("px4").airframe
    assert b.params == VehicleParams(mass_kg=1.5)
    # --profile: the profile of spec vehicles that name none (their params over its airframe)
    args = cli.build_parser().parse_args(["--spec", str(path), "--profile", "arducopter"])
    c0, c1 = cli.build_configs(args)
    assert (c0.profile, c1.profile) == ("px4", "arducopter")
    assert c1.params == dataclasses.replace(get_profile("arducopter").airframe, mass_kg=1.5)
    # without --spec
    args = cli.build_parser().parse_args(["--count", "2", "--profile", "px4"])
    assert [c.profile for c in cli.build_configs(args)] == ["px4", "px4"]


def test_spec_bad_profile(tmp_path: Path, capsys: Any) -> None:
    data = copy.deepcopy(SPEC)
    data["vehicles"][0]["params"] = {"frame": "quad_plus"}
    with pytest.raises(SpecError, match="vehicles\\[0\\].params.frame: the px4 profile flies"):
        load_spec(_write(tmp_path, data))
    data["vehicles"][0]["params"] = {}
    data["vehicles"][1]["profile"] = "betaflight"
    path = _write(tmp_path, data)
    with pytest.raises(SpecError, match="vehicles\\[1\\].profile: must be one of ideal, px4"):
        load_spec(path)
    assert cli.main(["--spec", str(path)]) == 2
    assert f"{path}: vehicles[1].profile: must be one of" in capsys.readouterr().err
    with pytest.raises(SystemExit) as info:
        cli.build_parser().parse_args(["--profile", "px5"])
    assert info.value.code == 2


def test_vehicle_advertises_and_flies_its_profile(ports: Any, mh: Any) -> None:
    """In-process vehicles (their sockets only bound, never used here): the parameter table
    and the airframe's inner loop follow the profile; PX4 gains set by PARAM_SET reach it."""
    vp = mh.make_config(0, ports, profile="px4", in_air=True)
    va = mh.make_config(1, ports, profile="arducopter", in_air=True)
    vi = mh.make_config(2, ports, in_air=True)
    vehicles = [SimVehicle(c, time.monotonic()) for c in (vp, va, vi)]
    try:
        px4, ardu, ideal = vehicles
        assert isinstance(px4.airframe.inner_loop, Px4InnerLoop)
        assert isinstance(ardu.airframe.inner_loop, ArduCopterInnerLoop)
        assert ideal.airframe.inner_loop is None
        assert px4.table.get("MPC_THR_HOVER") == 0.5 and px4.table.get("MC_ROLL_P") == 4.0
        assert px4.vp == get_profile("px4").airframe
        assert ardu.table.get("MOT_THST_HOVER") == pytest.approx(0.39)
        assert ardu.table.get("ATC_INPUT_TC") == 0.15 and ardu.table.spec("ATC_INPUT_TC").read_only
        assert "MC_ROLL_P" not in ideal.table and "ATC_INPUT_TC" not in ideal.table
        px4.table.set("MC_ROLL_P", 12.0)
        assert px4.airframe.inner_loop.gains.roll_p_1_s == 12.0
        px4.table.set("MC_ROLLRATE_MAX", 90.0)
        assert px4.airframe.inner_loop.gains.roll_rate_max_rad_s == pytest.approx(1.5707963)
    finally:
        for v in vehicles:
            v.close()
