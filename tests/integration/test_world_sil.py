"""world = "from_vehicle" on real processes: three sim-vehicles booted at PX4's default SITL home
(Zurich), 9,600 km from the scenario file's default [world] (which would be refused), and three
agents on real UDP and Zenoh that derive the world from vehicle 3's origin and start, adopt it
over Zenoh and fly the mission from their start positions."""

from __future__ import annotations

import json
import math
from pathlib import Path
from types import SimpleNamespace

import pytest

from mavformation.launch.plan import UNPLACED_SITE
from mavformation.scenario.load import load_scenario
from mavlink_common.geo import enu_from_geodetic

pytestmark = pytest.mark.integration

# GPS_GLOBAL_ORIGIN carries lat/lon in 1e-7 deg (alt in mm): the reference's origin, hence the
# derived world, is off the true one by under one unit per axis (rounded or truncated).
QUANTUM_M = math.hypot(1e-7, 1e-7) * math.pi / 180.0 * 6_371_000.0  # 1.6 cm


def test_agents_derive_the_world_from_vehicle_3(tmp_path: Path, sil: SimpleNamespace) -> None:
    src = sil.hover_toml(tmp_path / "hover_line3.toml", spacing_m=1.5, d_m=1.0, duration_s=3.0)
    sets = ("world.from_vehicle=3",)
    sc = load_scenario(src, sets)
    ports = sil.port_block(43)
    spec = sil.write_spec(sc, tmp_path / "vehicles.json", 0.0)  # homed at UNPLACED_SITE
    assert json.loads(spec.read_text())["world"]["lat_deg"] == UNPLACED_SITE.lat_deg
    procs = sil.Procs()
    agents = {}
    try:
        v = procs.start("sim", sil.vehicles_cmd(spec, ports), tmp_path / "sim.log", tier=1)
        sil.wait_ready(v)
        for i, vid in enumerate((1, 2, 3)):
            cmd = [
                sil.PY, "-m", "mavformation.cli", "agent", str(src), "--set", sets[0],
                "--vehicle-id", str(vid), "--api-port", str(ports.api_port_base + i),
                "--swarm", "it-world", "--out", str(tmp_path / "agents"),
                "--zenoh-listen", ports.zenoh_endpoint(i),
            ]  # fmt: skip
            for j in range(i):
                cmd += ["--zenoh-connect", ports.zenoh_endpoint(j)]
            agents[vid] = procs.start(f"agent-{vid}", cmd, tmp_path / f"agent{vid}.log")
        rcs = {vid: a.popen.wait(timeout=60) for vid, a in agents.items()}
    finally:
        procs.stop_all()
    texts = {vid: a.text() for vid, a in agents.items()}
    assert rcs == {1: 0, 2: 0, 3: 0}, texts
    worlds, firsts = {}, {}
    for vid, text in texts.items():
        lines = [json.loads(ln) for ln in text.splitlines() if ln.startswith("{")]
        (worlds[vid],) = [d["world"] for d in lines if "world" in d]
        firsts[vid] = next(d for d in lines if "pos_enu_m" in d)
        done = next(d for d in lines if d.get("done"))
        assert done["steps"] + done["own_missed"] >= sc.duration_s / sc.controller.ts_s
    assert len({json.dumps(w, sort_keys=True) for w in worlds.values()}) == 1  # one world
    w = worlds[1]
    assert w["from_vehicle"] == 3
    derived = type(UNPLACED_SITE)(w["lat_deg"], w["lon_deg"], w["alt_m"])
    err_m = enu_from_geodetic(UNPLACED_SITE, derived)
    print(
        f"derived world {w}; off the vehicles' true world by "
        f"{[round(float(x), 4) for x in err_m]} m; "
        f"first states {[firsts[v]['pos_enu_m'] for v in (1, 2, 3)]}"
    )
    assert math.hypot(err_m[0], err_m[1]) <= QUANTUM_M and abs(err_m[2]) <= 1e-3
    # Flown in the true world frame: every vehicle's first step at its start (each hovered there
    # on an open-loop hover stream for ~1 s before t = 0: the start check's 1 m is the bound).
    for vid in (1, 2, 3):
        start = sc.vehicle(vid).start_enu_m
        assert math.dist(firsts[vid]["pos_enu_m"], start) <= 1.0
