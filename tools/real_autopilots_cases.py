"""The flights of docs/real_autopilots.md: paper scenarios cut to the vehicles flown, on our
vehicle profiles (the offline runner) and on real autopilots (PX4 SIH,
ArduCopter SITL, each with one ``mavformation agent`` per vehicle), and the metrics read from
the agents' telemetry (what the agent sees: its vehicle's LOCAL_POSITION_NED against its
reference).

Metrics after the scenario's settle_time_s: commanded tilt mean [deg] (telemetry tilt_deg),
sway peak to peak [m] (largest of x and y of max - min of the position error), max error [m]
(3-D |position - reference|), rescued QP share (qp_rescued), QP p50 [ms] (qp_solve_us); Fig 10:
the 1-2 distance along y while the rule is on (min), the pushed vehicle's height error (max).
"""

from __future__ import annotations

import csv
import dataclasses
import json
import math
import socket
import subprocess
import sys
import threading
import time
import tomllib
from pathlib import Path
from typing import Any

import numpy as np
from pymavlink.dialects.v20 import common as mavlink
from tomli_w import dumps

from tools.real_autopilots_procs import API_PORT_BASE, Autopilots

PY = sys.executable
GCS_PORT = 14550
SIH_KDV_N_S_M = 1.0  # PX4 SIH default drag: F = -KDV (v + w_from); 1 m/s of wind ~ 1 N


def profiles_available() -> list[str]:
    """The sim-vehicles profiles this checkout offers (``ideal`` always)."""
    from mavformation.scenario import schema as config_schema

    names = {f.name for f in dataclasses.fields(config_schema.VehicleSpec)}
    if "profile" not in names:
        return ["ideal"]
    from sim_vehicles.physics.profiles import PROFILE_NAMES  # type: ignore[attr-defined,unused-ignore]

    return list(PROFILE_NAMES)


def cut_scenario(
    src: Path,
    dst: Path,
    ids: list[int],
    start: str,
    profile: str | None,
    sets: tuple[str, ...] = (),
) -> Path:
    """``src`` with only vehicles ``ids`` (their slots, rules among them, disturbances), and
    ``sets`` (``table.key=TOML value``, e.g. ``controller.rho=1.0``) applied."""
    doc = tomllib.loads(src.read_text())
    for item in sets:
        dotted, _, raw = item.partition("=")
        *tables, leaf = dotted.strip().split(".")
        node = doc
        for t in tables:
            node = node.setdefault(t, {})
        node[leaf] = tomllib.loads(f"v = {raw.strip()}")["v"]
    keep = set(ids)
    doc["start"] = start
    doc["name"] = f"{doc['name']}_{'_'.join(map(str, ids))}"
    doc["formation"]["slots"] = [s for s in doc["formation"]["slots"] if s["vehicle_id"] in keep]
    vehicles = []
    for v in doc["vehicles"]:
        if v["vehicle_id"] not in keep:
            continue
        if "collision" in v:
            v["collision"] = [c for c in v["collision"] if c["neighbour_id"] in keep]
            if not v["collision"]:
                del v["collision"]
        if profile is not None:
            v["profile"] = profile
        vehicles.append(v)
    doc["vehicles"] = vehicles
    dist = [d for d in doc.get("disturbances", []) if d["vehicle_id"] in keep]
    if dist:
        doc["disturbances"] = dist
    else:
        doc.pop("disturbances", None)
    dst.parent.mkdir(parents=True, exist_ok=True)
    dst.write_text(dumps(doc))
    return dst


def read_telemetry(path: Path) -> dict[int, dict[str, np.ndarray]]:
    rows: dict[int, list[dict[str, str]]] = {}
    with path.open() as fh:
        for r in csv.DictReader(fh):
            rows.setdefault(int(r["vehicle"]), []).append(r)
    out = {}
    for vid, rs in rows.items():
        cols = {}
        for k in ("t_s", "x_m", "y_m", "z_m", "ref_x_m", "ref_y_m", "ref_z_m", "tilt_deg",
                  "thrust_n", "qp_solve_us", "qp_rescued"):  # fmt: skip
            cols[k] = np.array([float(r[k]) if r[k] not in ("", "nan") else math.nan for r in rs])
        out[vid] = cols
    return out


def slot_metrics(tel: dict[str, np.ndarray], settle_s: float) -> dict[str, float]:
    w = tel["t_s"] >= settle_s
    err = np.column_stack([tel[f"{a}_m"][w] - tel[f"ref_{a}_m"][w] for a in "xyz"])
    solve = tel["qp_solve_us"][w]
    return {
        "tilt_mean_deg": float(np.mean(tel["tilt_deg"][w])),
        "sway_pp_m": float(max(np.ptp(err[:, 0]), np.ptp(err[:, 1]))),
        "max_error_m": float(np.max(np.linalg.norm(err, axis=1))),
        "rescued_share": float(np.mean(tel["qp_rescued"][w])),
        "qp_p50_ms": float(np.nanmedian(solve) / 1e3) if np.isfinite(solve).any() else math.nan,
        "n_steps": int(w.sum()),
    }


def fig10_metrics(tels: dict[int, dict[str, np.ndarray]], rule_from_s: float) -> dict[str, float]:
    t1, t2 = tels[1], tels[2]
    n = min(len(t1["t_s"]), len(t2["t_s"]))
    t = t2["t_s"][:n]
    w = t >= rule_from_s
    # each agent's own clock: pair rows by mission time (both at the control period)
    y1 = np.interp(t[w], t1["t_s"], t1["y_m"])
    dy = np.abs(t2["y_m"][:n][w] - y1)
    dz = np.abs(t2["z_m"] - t2["ref_z_m"])[t2["t_s"] >= rule_from_s]
    return {"min_dy_12_m": float(dy.min()), "max_height_error_2_m": float(dz.max())}


def error_trace(tel: dict[str, np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    err = np.linalg.norm(
        np.column_stack([tel[f"{a}_m"] - tel[f"ref_{a}_m"] for a in "xyz"]), axis=1
    )
    return tel["t_s"], err


def rms_error(a: dict[str, np.ndarray], from_s: float) -> float:
    t, e = error_trace(a)
    return float(np.sqrt(np.mean(e[t >= from_s] ** 2)))


def rms_difference(a: dict[str, np.ndarray], b: dict[str, np.ndarray], from_s: float) -> float:
    ta, ea = error_trace(a)
    tb, eb = error_trace(b)
    t = ta[(ta >= from_s) & (ta <= min(ta[-1], tb[-1]))]
    return float(np.sqrt(np.mean((np.interp(t, ta, ea) - np.interp(t, tb, eb)) ** 2)))


# ---------------------------------------------------------------------------- flights
def fly_offline(scenario: Path, out: Path, sets: list[str]) -> Path:
    """Our vehicle model through the offline runner (``mavformation scenario run``: the same
    agent and vehicle physics on a simulated clock, so a loaded machine does not change the
    flight; the QP times are still wall clock)."""
    cmd = [PY, "-m", "mavformation.cli", "scenario", "run", str(scenario), "--out", str(out),
           "--quiet", "--no-plots"]  # fmt: skip
    for s in sets:
        cmd += ["--set", s]
    log = out.parent / f"{out.name}.log"
    out.parent.mkdir(parents=True, exist_ok=True)
    with log.open("w") as fh:
        rc = subprocess.run(cmd, stdout=fh, stderr=subprocess.STDOUT, timeout=900).returncode
    if rc != 0:
        raise RuntimeError(f"scenario run {scenario.name} exited {rc}: see {log}")
    return out / "telemetry.csv"


class GcsParams:
    """PARAM_SET to vehicles over the GCS port (PX4 sends its GCS link to 14550)."""

    def __init__(self) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", GCS_PORT))
        self.sock.settimeout(0.1)
        self.mav = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)
        self.mav.robust_parsing = True
        self.addr: dict[int, tuple[str, int]] = {}
        self.time_s: dict[int, float] = {}
        self.stop = threading.Event()
        self.thread = threading.Thread(target=self._run, daemon=True)
        self.thread.start()

    def _run(self) -> None:
        while not self.stop.is_set():
            try:
                data, addr = self.sock.recvfrom(65536)
            except TimeoutError:
                continue
            except OSError:
                return
            for m in self.mav.parse_buffer(data) or ():
                self.addr[m.get_srcSystem()] = addr
                if m.get_type() == "LOCAL_POSITION_NED":
                    self.time_s[m.get_srcSystem()] = m.time_boot_ms / 1e3

    def set(self, sysid: int, name: str, value: float) -> None:
        msg = mavlink.MAVLink_param_set_message(sysid, 1, name.encode(), value, 9)
        for _ in range(3):
            self.sock.sendto(msg.pack(self.mav), self.addr[sysid])

    def close(self) -> None:
        self.stop.set()
        self.thread.join(timeout=2)
        self.sock.close()


def fly_px4(
    bin_path: Path, scenario: Path, out: Path, mission_start_s: float, truth: bool = False
) -> Path:
    """One PX4 SIH instance per vehicle (home: the world reference moved to its start), one
    agent each (ground start: the agent's own takeoff). A step disturbance becomes SIH wind
    (F = SIH_KDV v_wind on the 1 kg quad), switched on and off on the vehicle's own clock.
    ``truth``: also record SIH's truth beside PX4's estimate (real_autopilots_truth.py) into
    ``out/truth_<id>.json`` (home in ``out/homes.json``)."""
    from mavformation.scenario.load import load_scenario
    from mavlink_common.geo import geodetic_from_enu
    from tools.real_autopilots_procs import TRUTH_PORT_BASE
    from tools.real_autopilots_truth import RawRecorder

    sc = load_scenario(scenario, [])
    aps = Autopilots(out)
    gcs = GcsParams()
    recorders: dict[int, RawRecorder] = {}
    try:
        ids = [v.vehicle_id for v in sc.vehicles]
        homes = {}
        for i, v in enumerate(sc.vehicles):
            e, n = float(v.start_enu_m[0]), float(v.start_enu_m[1])
            home = geodetic_from_enu(sc.world, e, n, 0.0)
            homes[v.vehicle_id] = (home.lat_deg, home.lon_deg, home.alt_m)
            if truth:
                recorders[v.vehicle_id] = RawRecorder(TRUTH_PORT_BASE + i)
            aps.px4(bin_path, i, home)
        out.mkdir(parents=True, exist_ok=True)
        (out / "homes.json").write_text(json.dumps(homes))
        agents = []
        for i, vid in enumerate(ids):
            cmd = [PY, "-m", "mavformation.cli", "agent", str(scenario), "--vehicle-id", str(vid),
                   "--api-port", str(API_PORT_BASE + i), "--out", str(out / "agents"),
                   "--mission-start-s", str(mission_start_s), "--disturbances", "ignore",
                   "--zenoh-listen", f"tcp/127.0.0.1:{7450 + i}"]  # fmt: skip
            for j in range(len(ids)):
                if j != i:
                    cmd += ["--zenoh-connect", f"tcp/127.0.0.1:{7450 + j}"]
            agents.append(aps.start(f"agent_{vid}", cmd, out))
        winds = [(d.vehicle_id, d.start_s, d.end_s, d.force_enu_n) for d in sc.disturbances
                 if d.kind == "step"]  # fmt: skip
        done: set[tuple[int, str]] = set()
        while any(a.alive() for a in agents):
            for vid, t0, t1, f in winds:
                t = gcs.time_s.get(vid, -math.inf) - mission_start_s
                if t >= t0 and (vid, "on") not in done:
                    # SIH: wind "from" north/east; apparent velocity v + w, drag -KDV (v + w)
                    gcs.set(vid, "SIH_WIND_N", -float(f[1]) / SIH_KDV_N_S_M)
                    gcs.set(vid, "SIH_WIND_E", -float(f[0]) / SIH_KDV_N_S_M)
                    done.add((vid, "on"))
                if t >= t1 and (vid, "off") not in done:
                    gcs.set(vid, "SIH_WIND_N", 0.0)
                    gcs.set(vid, "SIH_WIND_E", 0.0)
                    done.add((vid, "off"))
            time.sleep(0.02)
        rcs = {a.name: a.popen.returncode for a in agents}
        (out / "agents_exit.json").write_text(json.dumps(rcs))
    finally:
        for vid, rec in recorders.items():
            rec.close()
            rec.save(out / f"truth_{vid}.json")
        gcs.close()
        aps.stop_all()
    return merge(out / "agents", out / "telemetry.csv")


def merge(agents_dir: Path, dst: Path) -> Path:
    from mavformation.launch.swarm import merge_telemetry

    merge_telemetry(agents_dir, dst)
    return dst


def fly_arducopter(bin_path: Path, scenario: Path, out: Path) -> Path:
    """One ArduCopter SITL, taken off by this script in GUIDED (issue 14: the agent cannot take
    it off the ground yet), then one agent with an air start from its hover."""
    from mavformation.adapters.mavlink.link import MavlinkVehicleLink
    from mavformation.scenario.load import load_scenario
    from mavlink_common.geo import geodetic_from_enu
    from tools.real_autopilots_measure import connect_patiently, link_config, take_off

    sc = load_scenario(scenario, [])
    v = sc.vehicles[0]
    aps = Autopilots(out)
    try:
        home = geodetic_from_enu(sc.world, float(v.start_enu_m[0]), float(v.start_enu_m[1]), 0.0)
        aps.arducopter(bin_path, 0, v.vehicle_id, home)
        c = sc.controller
        with MavlinkVehicleLink(link_config("arducopter", sc.world, c.mass_kg, c.g_m_s2)) as link:
            connect_patiently(link, 150.0)
            take_off(link, "arducopter", sc.world.alt_m, 180.0)
            s = link.wait_state(1.0)
            start_s = (s.t_s if s else 0.0) + 25.0  # the agent connects, waits, takes GUIDED_NOGPS
        cmd = [PY, "-m", "mavformation.cli", "agent", str(scenario), "--vehicle-id",
               str(v.vehicle_id), "--api-port", str(API_PORT_BASE), "--out", str(out / "agents"),
               "--mission-start-s", f"{start_s:.3f}", "--autopilot", "ardupilot",
               "--disturbances", "ignore"]  # fmt: skip
        agent = aps.start(f"agent_{v.vehicle_id}", cmd, out)
        agent.popen.wait(timeout=sc.duration_s + 120.0)
        (out / "agents_exit.json").write_text(json.dumps({agent.name: agent.popen.returncode}))
    finally:
        aps.stop_all()
    return merge(out / "agents", out / "telemetry.csv")


def metrics_json(obj: Any) -> Any:
    return json.loads(json.dumps(obj, default=float))
