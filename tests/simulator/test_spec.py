"""`sim-vehicles --spec FILE.json` (docs/mavlink.md, "Vehicle spec file"): parsing, every error
kind (exit 2, ``"<file>: <key path>: <rule>"``), and real lockstep subprocesses whose vehicles
start where the spec says, face its yaw, and feel its scheduled disturbance on time, flying
bit-for-bit the trajectory of an offline ``Airframe`` given the same commands."""

from __future__ import annotations

import copy
import json
import math
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from mavlink_common.geo import GeoPoint, offset
from sim_vehicles import cli
from sim_vehicles.autopilot.setpoints import AttitudeSetpoint, validate_attitude_target
from sim_vehicles.physics.airframe import Airframe
from sim_vehicles.physics.attitude_control import AttitudeThrustCmd
from sim_vehicles.physics.disturbance import Disturbance, GustForce, RampForce, StepForce, force_at
from sim_vehicles.physics.params import VehicleParams
from sim_vehicles.spec import SpecError, load_spec
from tests.support.procs import ready_lines

MASK = 0b0000_0111  # attitude + thrust, body rates ignored
EXAMPLE: dict[str, Any] = {
    "version": 1,
    "world": {"lat_deg": -23.2108, "lon_deg": -45.8761, "alt_m": 600.0},
    "mission_start_s": 0.0,
    "vehicles": [
        {
            "sysid": 1,
            "instance": 0,
            "start_ned_m": [2.0, 0.0, -2.0],
            "yaw_rad": 1.5707963267948966,
            "params": {"att_natural_freq_rad_s": 60.0},
            "disturbances": [
                {"kind": "step", "force_ned_n": [-1.4, 0.0, 0.0], "start_s": 8.0, "end_s": 16.0},
                {"kind": "ramp", "force_ned_n": [0, 1, 0], "start_s": 1.0, "ramp_s": 2.0},
                {
                    "kind": "gust",
                    "amplitude_ned_n": [0, 1, 0],
                    "frequency_hz": 0.5,
                    "start_s": 3.0,
                    "end_s": 9.0,
                },
            ],
        }
    ],
}


def _write(tmp_path: Path, data: Any, name: str = "spec.json") -> Path:
    p = tmp_path / name
    p.write_text(json.dumps(data) if not isinstance(data, str) else data)
    return p


# ---------------------------------------------------------------------- parsing
def test_valid_spec(tmp_path: Path) -> None:
    data = copy.deepcopy(EXAMPLE)
    data["vehicles"].append(
        {"sysid": 9, "start_ned_m": [0, 3, 0], "disturbances": [
            {"kind": "step", "force_ned_n": [0, 0, 1], "start_s": 0.5, "end_s": None}
        ]}
    )  # fmt: skip
    spec = load_spec(_write(tmp_path, data))
    assert spec.world == GeoPoint(-23.2108, -45.8761, 600.0) and spec.mission_start_s == 0.0
    a, b = spec.vehicles
    assert (a.sysid, a.instance, a.start_ned_m, a.yaw_rad) == (1, 0, (2.0, 0.0, -2.0), math.pi / 2)
    assert a.params == VehicleParams(att_natural_freq_rad_s=60.0)
    assert a.disturbances == (
        StepForce((-1.4, 0.0, 0.0), 8.0, 16.0),
        RampForce((0.0, 1.0, 0.0), 1.0, 2.0),
        GustForce((0.0, 1.0, 0.0), 0.5, 3.0, 9.0),
    )
    # defaults: instance = list index, yaw 0, default params, end_s null = never ends
    assert (b.sysid, b.instance, b.yaw_rad, b.params) == (9, 1, 0.0, VehicleParams())
    assert b.disturbances == (StepForce((0.0, 0.0, 1.0), 0.5, math.inf),)


def test_spec_configs(tmp_path: Path) -> None:
    """instance -> ports; z = 0 -> --in-air-height; yaw, params, disturbances, mission start."""
    data = copy.deepcopy(EXAMPLE)
    data["mission_start_s"] = 1.5
    data["vehicles"][0]["instance"] = 3
    data["vehicles"][0]["params"] = {"mass_kg": 1.2, "inertia_kg_m2": [0.02, 0.02, 0.03]}
    data["vehicles"].append({"sysid": 4, "instance": 0, "start_ned_m": [0, 3, 0]})
    path = _write(tmp_path, data)
    a = cli.build_parser().parse_args(
        ["--spec", str(path), "--in-air", "--in-air-height", "3", "--api-port-base", "40000"]
    )
    c0, c1 = cli.build_configs(a)
    assert c0.api_remote == ("127.0.0.1", 40003) and c0.gcs_local == ("127.0.0.1", 18573)
    assert c1.api_remote == ("127.0.0.1", 40000)
    assert c0.start_world_ned_m == (2.0, 0.0, -2.0) and c1.start_world_ned_m == (0.0, 3.0, -3.0)
    assert c0.yaw_rad == math.pi / 2 and c0.mission_start_s == c1.mission_start_s == 1.5
    assert c0.params == VehicleParams(mass_kg=1.2, inertia_kg_m2=(0.02, 0.02, 0.03))
    assert len(c0.disturbances) == 3 and c1.disturbances == ()
    assert c0.world_ref == GeoPoint(-23.2108, -45.8761, 600.0)


def _set(path: str, value: Any) -> Any:
    """A mutation of EXAMPLE: set (or, for value None, delete) the key at ``path``."""

    def mutate(data: dict[str, Any]) -> None:
        keys: list[Any] = [int(k) if k.isdigit() else k for k in path.split("/")]
        node: Any = data
        for k in keys[:-1]:
            node = node[k]
        if value is None:
            del node[keys[-1]]
        else:
            node[keys[-1]] = value

    return mutate


V0 = "vehicles/0"
ERRORS = [
    # unknown keys
    (_set("colour", 1), "colour: unknown key"),
    (_set(f"{V0}/yaw_deg", 90), "vehicles[0].yaw_deg: unknown key"),
    (_set("world/x", 1), "world.x: unknown key"),
    (_set(f"{V0}/disturbances/0/ramp_s", 1.0), "vehicles[0].disturbances[0].ramp_s: unknown key"),
    # bad params
    (_set(f"{V0}/params/massy", 1.0), "vehicles[0].params.massy: unknown key (allowed: "),
    (_set(f"{V0}/params/att_damping", -1), "vehicles[0].params.att_damping: must be > 0, got -1"),
    (_set(f"{V0}/params/frame", "hexa"), "vehicles[0].params.frame: must be one of"),
    (_set(f"{V0}/params/mass_kg", "1"), "vehicles[0].params.mass_kg: must be a number"),
    (_set(f"{V0}/params/inertia_kg_m2", [1, 2]), "params.inertia_kg_m2: must be a list of 3"),
    # missing required keys
    (_set(f"{V0}/sysid", None), "vehicles[0].sysid: required key missing"),
    (_set(f"{V0}/start_ned_m", None), "vehicles[0].start_ned_m: required key missing"),
    (_set("world", None), "world: required key missing"),
    (_set("world/alt_m", None), "world.alt_m: required key missing"),
    # wrong types and values
    (_set("version", 2), "version: must be 1, got 2"),
    (_set(f"{V0}/sysid", 1.0), "vehicles[0].sysid: must be an integer, got 1.0"),
    (_set(f"{V0}/sysid", 255), "vehicles[0].sysid: must be in 1..254"),
    (_set(f"{V0}/instance", -1), "vehicles[0].instance: must be >= 0"),
    (_set(f"{V0}/start_ned_m", [0, 0]), "vehicles[0].start_ned_m: must be a list of 3 numbers"),
    (_set(f"{V0}/start_ned_m", [0, "a", 0]), "vehicles[0].start_ned_m[1]: must be a number"),
    (_set(f"{V0}/start_ned_m", [0, 0, 1]), "vehicles[0].start_ned_m: z = 1.0 > 0 is below"),
    (_set(f"{V0}/yaw_rad", True), "vehicles[0].yaw_rad: must be a number, got a boolean"),
    (_set("vehicles", []), "vehicles: must be a non-empty list"),
    (_set("mission_start_s", -1.0), "mission_start_s: must be >= 0 s"),
    (_set("world/lat_deg", 95.0), "world.lat_deg: latitude must be in"),
    # bad disturbances
    (_set(f"{V0}/disturbances/0/kind", "wind"), "disturbances[0].kind: must be one of"),
    (_set(f"{V0}/disturbances/0/end_s", 4.0), "disturbances[0].end_s: must be > start_s (8.0)"),
    (_set(f"{V0}/disturbances/1/ramp_s", 0), "disturbances[1].ramp_s: must be finite and > 0"),
    (_set(f"{V0}/disturbances/2/frequency_hz", None), "disturbances[2].frequency_hz: required"),
    (_set(f"{V0}/disturbances/0/force_ned_n", [1]), "disturbances[0].force_ned_n: must be a list"),
    (_set(f"{V0}/disturbances", {}), "vehicles[0].disturbances: must be a list"),
]


@pytest.mark.parametrize(("mutate", "message"), ERRORS, ids=[e[1][:40] for e in ERRORS])
def test_spec_errors(tmp_path: Path, capsys: Any, mutate: Any, message: str) -> None:
    data = copy.deepcopy(EXAMPLE)
    mutate(data)
    path = _write(tmp_path, data)
    with pytest.raises(SpecError, match="^" + str(path).replace(".", r"\.") + ": "):
        load_spec(path)
    assert cli.main(["--spec", str(path)]) == 2
    err = capsys.readouterr().err
    assert f"sim-vehicles: {path}: " in err and message in err, err


def test_duplicate_sysid_and_instance(tmp_path: Path, capsys: Any) -> None:
    data = copy.deepcopy(EXAMPLE)
    data["vehicles"].append({"sysid": 1, "instance": 1, "start_ned_m": [0, 2, 0]})
    assert cli.main(["--spec", str(_write(tmp_path, data))]) == 2
    assert "vehicles[1].sysid: duplicate sysid 1 (also vehicles[0])" in capsys.readouterr().err
    data["vehicles"][1]["sysid"] = 2
    data["vehicles"][1]["instance"] = 0
    assert cli.main(["--spec", str(_write(tmp_path, data))]) == 2
    assert "vehicles[1].instance: duplicate instance 0" in capsys.readouterr().err


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("{", "line 1 column 2: invalid JSON"),
        ('{"version": 1, "version": 1}', "duplicate key 'version'"),
        (json.dumps(EXAMPLE).replace("16.0", "Infinity"), "Infinity is not JSON"),
        ("[1]", ": top level: must be an object, got a list [1]"),
    ],
)
def test_spec_bad_json(tmp_path: Path, capsys: Any, text: str, message: str) -> None:
    assert cli.main(["--spec", str(_write(tmp_path, text))]) == 2
    assert message in capsys.readouterr().err


def test_spec_exclusive_options(tmp_path: Path, capsys: Any) -> None:
    path = str(_write(tmp_path, EXAMPLE))
    for extra in (["--count", "2"], ["--home-lat", "10"], ["--sysids", "1"], ["--base-sysid", "3"]):
        assert cli.main(["--spec", path, *extra]) == 2
        assert f"--spec replaces {extra[0]}" in capsys.readouterr().err
    assert cli.main(["--spec", str(tmp_path / "missing.json")]) == 2
    assert "missing.json: cannot read" in capsys.readouterr().err


def _run_cli(mh: Any, *args: str) -> subprocess.CompletedProcess[str]:
    cmd = [sys.executable, "-m", "sim_vehicles.cli", *args]
    return subprocess.run(cmd, cwd=mh.REPO, capture_output=True, text=True, timeout=30)


def test_spec_errors_subprocess(tmp_path: Path, mh: Any) -> None:
    """Exit 2 before any socket opens (the default ports would otherwise be bound)."""
    bad_param = copy.deepcopy(EXAMPLE)
    bad_param["vehicles"][0]["params"]["rotor_speed_max_rad_s"] = 100.0
    p1 = _write(tmp_path, bad_param, "bad_param.json")
    r = _run_cli(mh, "--spec", str(p1), "--duration", "5")
    assert r.returncode == 2 and not ready_lines(r.stdout)
    assert f"{p1}: vehicles[0].params.rotor_speed_max_rad_s: hover impossible" in r.stderr
    unknown = copy.deepcopy(EXAMPLE)
    unknown["vehicles"][0]["start"] = [0, 0, 0]
    p2 = _write(tmp_path, unknown, "unknown.json")
    r = _run_cli(mh, "--spec", str(p2), "--duration", "5")
    assert r.returncode == 2 and f"{p2}: vehicles[0].start: unknown key" in r.stderr


# ---------------------------------------------------------------------- real vehicles
A_START, A_YAW, A_MASS = (2.0, -1.0, -2.0), math.pi / 2, 1.2
B_START, B_YAW = (-1.0, 3.0, 0.0), -0.8  # z = 0: flies at --in-air-height
F_N, START_S, END_S = -1.4, 0.4, 1.4
STEPS = 80


def _flight_spec(mission_start_s: float) -> dict[str, Any]:
    return {
        "version": 1,
        "world": {"lat_deg": -23.2108, "lon_deg": -45.8761, "alt_m": 600.0},
        "mission_start_s": mission_start_s,
        "vehicles": [
            {
                "sysid": 7,
                "instance": 0,
                "start_ned_m": list(A_START),
                "yaw_rad": A_YAW,
                "params": {"mass_kg": A_MASS},
                "disturbances": [
                    {"kind": "step", "force_ned_n": [F_N, 0, 0], "start_s": START_S, "end_s": END_S}
                ],
            },
            {"sysid": 3, "instance": 2, "start_ned_m": list(B_START), "yaw_rad": B_YAW},
        ],
    }


def _collect(c: Any, t_ms: int, timeout: float = 2.0) -> tuple[Any, list[Any]]:
    """LOCAL_POSITION_NED of ``t_ms`` and the ATTITUDEs seen before it."""
    atts = []
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        m = c.recv(["LOCAL_POSITION_NED", "ATTITUDE"], deadline - time.monotonic())
        if m is None:
            break
        if m.get_type() == "ATTITUDE":
            atts.append(m)
        elif m.time_boot_ms == t_ms:
            return m, atts
    raise AssertionError(f"no LOCAL_POSITION_NED for t = {t_ms} ms")


def _lpos(m: Any) -> list[float]:
    return [m.x, m.y, m.z, m.vx, m.vy, m.vz]


def _fly(tmp_path: Path, mh: Any, common_origin: bool, mission_start_s: float) -> None:
    ports = mh.allocate_ports()
    path = _write(tmp_path, _flight_spec(mission_start_s))
    args = ["--spec", str(path), "--lockstep", "--in-air", "--in-air-height", "2.5"]
    args += [*ports.cli_args(), "--lockstep-timeout", "2", "--duration", "60"]
    args += ["--common-origin"] if common_origin else []
    world = GeoPoint(-23.2108, -45.8761, 600.0)
    b_z = -2.5
    if common_origin:
        a0, b0, a_origin = A_START, (B_START[0], B_START[1], b_z), world
    else:
        a0, b0, a_origin = (0.0, 0.0, A_START[2]), (0.0, 0.0, b_z), offset(world, *A_START[:2], 0)
    with (
        mh.run_subprocess(args),
        mh.client(ports.api_port_base) as ca,
        mh.client(ports.api_port_base + 2) as cb,
    ):
        # step 0: where the spec says, in the vehicle's local frame; facing the spec's yaw
        step0 = []
        for c, sysid, p0, yaw in ((ca, 7, a0, A_YAW), (cb, 3, b0, B_YAW)):
            m = c.recv("LOCAL_POSITION_NED", 3.0, time_boot_ms=0)
            assert m is not None and _lpos(m) == [*np.float32(p0).tolist(), 0.0, 0.0, 0.0]
            step0.append(_lpos(m))
            att = c.recv("ATTITUDE", 3.0, time_boot_ms=0)
            assert att is not None and att.yaw == pytest.approx(yaw, abs=1e-6)
            assert c.recv("HEARTBEAT", 3.0).get_srcSystem() == sysid
        origin = ca.recv("GPS_GLOBAL_ORIGIN", 3.0)
        assert origin is not None
        assert (origin.latitude, origin.longitude, origin.altitude) == (
            round(a_origin.lat_deg * 1e7),
            round(a_origin.lon_deg * 1e7),
            round(a_origin.alt_m * 1000),
        )
        # vehicle A in OFFBOARD on a fixed level hover setpoint at the spec's yaw
        hover = ca.get_param(7, "MPC_THR_HOVER").param_value
        assert hover == pytest.approx(VehicleParams(mass_kg=A_MASS).hover_thrust_norm, rel=1e-6)
        q = [math.cos(A_YAW / 2), 0.0, 0.0, math.sin(A_YAW / 2)]
        ca.mav.set_attitude_target_send(99_999, 7, 1, MASK, q, 0, 0, 0, hover)  # releases nothing
        ack = ca.set_mode_px4(7, 6)
        assert ack is not None and ack.result == 0
        a_states, b_atts, b_last = [step0[0]], [], None
        for k in range(STEPS):
            ca.mav.set_attitude_target_send(20 * k, 7, 1, MASK, q, 0, 0, 0, hover)
            cb.mav.set_attitude_target_send(20 * k, 3, 1, MASK, [1, 0, 0, 0], 0, 0, 0, 0.5)
            m, _ = _collect(ca, 20 * (k + 1))
            a_states.append(_lpos(m))
            b_last, atts = _collect(cb, 20 * (k + 1))
            b_atts += atts
    # A: exactly the offline Airframe under the same command and force_at(d, t_mission)
    sp = validate_attitude_target(0, MASK, np.float32(q).tolist(), (0.0, 0.0, 0.0), hover)
    assert isinstance(sp, AttitudeSetpoint)
    cmd = AttitudeThrustCmd(sp.q_ned_frd, sp.thrust)
    dist: list[Disturbance] = [StepForce((F_N, 0.0, 0.0), START_S, END_S)]
    air = Airframe(VehicleParams(mass_kg=A_MASS), a0, A_YAW)
    expected = [air.state.pos_ned_m.tolist() + air.state.vel_ned_m_s.tolist()]
    for _ in range(STEPS):
        air.step(cmd, 0.02, force_at(dist, air.t_s - mission_start_s))
        expected.append(air.state.pos_ned_m.tolist() + air.state.vel_ned_m_s.tolist())
    assert np.array_equal(np.array(a_states), np.float32(expected)), "not the offline trajectory"
    # the step force: nothing before start_s, then dv = F/m t within 2 %
    t = np.arange(STEPS + 1) * 0.02 - mission_start_s
    vx = np.array(a_states)[:, 3]
    before = t <= START_S + 1e-9
    assert np.all(np.abs(vx[before]) < 1e-6), vx[before]
    during = (t > START_S + 1e-9) & (t <= END_S + 1e-9)
    want = F_N / A_MASS * (t[during] - START_S)
    assert np.allclose(vx[during], want, rtol=0.02), (vx[during], want)
    after = t > END_S + 1e-9
    assert np.allclose(vx[after], F_N / A_MASS * (END_S - START_S), rtol=0.02)
    # B: in HOLD, its own controller holds the start and the spec's yaw
    assert b_last is not None and len(b_atts) >= STEPS
    assert all(a.yaw == pytest.approx(B_YAW, abs=1e-4) for a in b_atts)
    assert _lpos(b_last)[:3] == pytest.approx(list(b0), abs=1e-3)


def test_spec_lockstep_own_origin(tmp_path: Path, mh: Any) -> None:
    _fly(tmp_path, mh, common_origin=False, mission_start_s=0.2)


def test_spec_lockstep_common_origin(tmp_path: Path, mh: Any) -> None:
    _fly(tmp_path, mh, common_origin=True, mission_start_s=0.0)
