"""`mavformation identify` against a real ``sim-vehicles`` process (real UDP, real pymavlink
framing, real processes; run inside ``unshare -n`` like every socket test).

Truth for the `ideal` vehicle (sim_vehicles/physics/params.py), derived from its physics:
- roll/pitch: a PD loop with the damping on the measured rate, wn^2 / (tau_m s^3 + s^2 + 2 zeta
  wn s + wn^2) from attitude command to attitude: its mean delay (first moment of the impulse
  response, d/ds ln(den) at 0) is 2 zeta / wn, whatever the motor lag tau_m. Lateral
  acceleration = g tan(tilt), so the same holds for acceleration.
- thrust: rotor speed follows with the motor lag tau_m; small-signal thrust ~ w^2 follows with
  the same tau_m: mean delay tau_m.
- the setpoint answering the state of time t_k is applied by the vehicle from its next tick on:
  between 0 and one control step (20 ms) later.
So the fit's tau + d (the quantity it determines best) must lie in [truth, truth + 20 ms],
widened by its own 95 % interval and one grid step (5 ms).
"""

from __future__ import annotations

import json
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest

from mavformation.adapters.mavlink.link import MavlinkLinkConfig, MavlinkVehicleLink
from mavformation.adapters.mavlink.view import px4_mode_is
from mavformation.agent.identify import IdentifyConfig, IdentifyFailed, identify
from mavformation.scenario.load import load_scenario
from mavlink_common.geo import GeoPoint
from sim_vehicles.physics.params import VehicleParams
from tests.support.ports import port_block
from tests.support.procs import REPO, Procs, wait_ready

pytestmark = [pytest.mark.integration, pytest.mark.timeout(180)]

SCENARIO = REPO / "tools" / "scenarios" / "paper_fig8.toml"
STEP_S, GRID_S = 0.02, 0.005
PX4_AUTO, PX4_LOITER = 4, 3


def _vehicle(procs: Procs, tmp: Path, k: int, *extra: str) -> int:
    ports = port_block(k)
    w = load_scenario(SCENARIO).world  # at the scenario's world: the agent refuses a far origin
    home = ["--home-lat", str(w.lat_deg), "--home-lon", str(w.lon_deg), "--home-alt", str(w.alt_m)]
    cmd = [sys.executable, "-m", "sim_vehicles.cli", "--count", "1", *ports.vehicle_args(), *home,
           *extra]  # fmt: skip
    wait_ready(procs.start("sim-vehicles", cmd, tmp / "sim.log", tier=1))
    return ports.api_port_base


def _identify_cli(port: int, tmp: Path) -> subprocess.CompletedProcess[str]:
    cmd = [sys.executable, "-m", "mavformation.cli", "identify", str(SCENARIO), "--vehicle-id",
           "1", "--api-port", str(port), "--json", str(tmp / "id.json")]  # fmt: skip
    return subprocess.run(cmd, cwd=REPO, capture_output=True, text=True, timeout=120)


def test_recovers_the_ideal_loop(tmp_path: Path) -> None:
    procs = Procs()
    try:
        port = _vehicle(procs, tmp_path, 61, "--in-air", "--in-air-height", "2")
        run = _identify_cli(port, tmp_path)
    finally:
        procs.stop_all()
    assert run.returncode == 0, run.stderr
    print(run.stderr)
    ctrl = tomllib.loads(run.stdout.split("\n", 1)[1])["controller"]
    assert set(ctrl) == {"inner_loop_tau_s", "inner_loop_delay_steps"}
    res = json.loads((tmp_path / "id.json").read_text())
    p = VehicleParams()
    truth = {
        "x": 2 * p.att_damping / p.att_natural_freq_rad_s,
        "y": 2 * p.att_damping / p.att_natural_freq_rad_s,
        "z": p.motor_time_constant_s,
    }
    for axis, mean_delay_s in truth.items():
        f = res["axes"][axis]
        lo, hi = f["lag_sum_ci_s"]
        assert lo - GRID_S <= mean_delay_s + STEP_S and hi + GRID_S >= mean_delay_s, (axis, f)
        assert f["gain"] == pytest.approx(1.0, abs=0.05), (axis, f)
    # printed values: the delay in whole steps, the remainder of each axis's tau + d in its tau
    steps = ctrl["inner_loop_delay_steps"]
    for axis, tau in zip("xyz", ctrl["inner_loop_tau_s"], strict=True):
        want = max(0.0, res["axes"][axis]["lag_sum_s"] - steps * STEP_S)
        assert tau == pytest.approx(want, abs=1e-3), axis
    assert "vehicle back in hold" in run.stderr


def test_refused_on_the_ground(tmp_path: Path) -> None:
    procs = Procs()
    try:
        port = _vehicle(procs, tmp_path, 62)
        run = _identify_cli(port, tmp_path)
    finally:
        procs.stop_all()
    assert run.returncode == 3, run.stderr
    assert "identify refused: the vehicle is not armed" in run.stderr
    assert "[controller]" not in run.stdout and not (tmp_path / "id.json").exists()


def test_excursion_aborts_back_to_hold(tmp_path: Path) -> None:
    """Steps of 5 deg for 2 s move the vehicle about g tan(5 deg) (2 s)^2 / 2 ~ 1.7 m before
    the weak position hold turns it: a 0.5 m excursion bound must end the steps, in HOLD."""
    procs = Procs()
    try:
        port = _vehicle(procs, tmp_path, 63, "--in-air", "--in-air-height", "2")
        w = load_scenario(SCENARIO).world
        cfg = MavlinkLinkConfig(mass_kg=1.0, world_ref=GeoPoint(w.lat_deg, w.lon_deg, w.alt_m),
                                listen_port=port)  # fmt: skip
        with MavlinkVehicleLink(cfg) as link:
            link.connect(20.0)
            idc = IdentifyConfig(tilt_step_deg=5.0, step_s=2.0, max_excursion_m=0.5)
            with pytest.raises(IdentifyFailed, match=r"excursion .* > 0.5 m.*back in hold"):
                identify(link, idc, 1.0, 9.81, say=print)
            assert px4_mode_is(PX4_AUTO, PX4_LOITER)(link.status().custom_mode)
    finally:
        procs.stop_all()
