"""Measure the agreed mission start on real autopilots' own streams (docs/mission_clock.md).

    tools/start_sync.py --vehicles px4-sih --bin /work/sitl/px4/build/px4_sitl_default/bin/px4
    tools/start_sync.py --vehicles ardupilot-sitl --bin .../arducopter [--doc]

Three autopilots (one process each, homed at their starts, booted on the ground, each at its own
moment), three agents with no clock flag: they take off, agree t = 0 over Zenoh, map it into
their vehicle's boot clock by TIMESYNC, fly a short hover and hand back. A ground station on the
autopilots' GCS link (UDP 14550) keeps every ATTITUDE (time_boot_ms, arrival on our Unix clock).
A vehicle's boot instant on the wall clock is the smallest arrival - time_boot_ms over the
messages of the 3 s before t0 (loopback delivery only delays; the window keeps a clock that
runs slow or fast over the minutes since boot out of it), and its mission start is that instant
plus the mission_start_s its agent took. The spread of the starts is the figure.

Runs in a private loopback-only network namespace (re-executes itself in one). ``--doc`` writes
the result into docs/start_sync.json and the table of docs/mission_clock.md (between its
``start-sync`` markers), keeping the other kind's row.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Any

from pymavlink.dialects.v20 import common as mavlink

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from mavformation.launch.autopilots import (  # noqa: E402
    AGENT_AUTOPILOT,
    GCS_PORT,
    READY_TEXT,
    autopilot_children,
    check_binary,
    ensure_netns,
    free_px4_instances,
)
from mavformation.scenario.load import load_scenario  # noqa: E402

DOC_JSON = REPO / "docs" / "start_sync.json"
DOC_MD = REPO / "docs" / "mission_clock.md"
BOOT_GAP_S = 5.0  # after each autopilot is ready, before the next is started
WINDOW_S = 3.0  # the boot instant is read from the messages of this long before t0
SCENARIO = """
name = "start_sync"
duration_s = {duration_s}
settle_time_s = 0.0
start = "ground"
[formation.trajectory]
origin_enu_m = [0.0, 0.0, 2.5]
speed_m_s = 0.0
{slots}
{vehicles}
"""


def scenario_text(duration_s: float = 4.0) -> str:
    slots = vehicles = ""
    for vid in (1, 2, 3):
        y = 3.0 * (vid - 1)
        slots += f"[[formation.slots]]\nvehicle_id = {vid}\noffset_m = [0.0, {y}, 0.0]\n"
        vehicles += f"[[vehicles]]\nvehicle_id = {vid}\nstart_enu_m = [0.0, {y}, 2.5]\n"
    return SCENARIO.format(slots=slots, vehicles=vehicles, duration_s=duration_s)


class Gcs:
    """UDP 127.0.0.1:14550: every ATTITUDE of every vehicle, (time_boot_ms, arrival Unix s)."""

    def __init__(self, port: int) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", port))
        self.sock.settimeout(0.2)
        self.mav = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)
        self.mav.robust_parsing = True
        self.seen: dict[int, list[tuple[int, float]]] = {}
        self.asked: set[int] = set()
        self.stop = threading.Event()
        self.thread = threading.Thread(target=self.run, daemon=True)
        self.thread.start()

    def run(self) -> None:
        while not self.stop.is_set():
            try:
                data, addr = self.sock.recvfrom(65536)
            except TimeoutError:
                continue
            t = time.time()
            for m in self.mav.parse_buffer(data) or []:
                vid = m.get_srcSystem()
                if m.get_type() == "ATTITUDE":
                    self.seen.setdefault(vid, []).append((m.time_boot_ms, t))
                elif m.get_type() == "HEARTBEAT" and vid not in self.asked:
                    self.asked.add(vid)  # ArduPilot streams nothing on it unless asked
                    ask = self.mav.command_long_encode(
                        vid, 1, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 0,
                        mavlink.MAVLINK_MSG_ID_ATTITUDE, 20_000, 0, 0, 0, 0, 0,
                    )  # fmt: skip
                    self.sock.sendto(ask.pack(self.mav), addr)

    def boot_unix_s(self, vid: int, t0_unix_s: float) -> float:
        near = [
            t - tbm / 1e3
            for tbm, t in self.seen.get(vid, [])
            if t0_unix_s - WINDOW_S <= t <= t0_unix_s
        ]
        if not near:
            raise SystemExit(f"error: no ATTITUDE of vehicle {vid} in the {WINDOW_S:g} s before t0")
        return min(near)

    def close(self) -> None:
        self.stop.set()
        self.thread.join(2.0)
        self.sock.close()


def start(
    cmd: list[str], log: Path, cwd: Path | None = None, env: dict[str, str] | None = None
) -> subprocess.Popen[bytes]:
    fh = log.open("wb")
    return subprocess.Popen(cmd, cwd=cwd, env=env, stdout=fh, stderr=subprocess.STDOUT,
                            start_new_session=True)  # fmt: skip


def wait_text(log: Path, text: str, timeout_s: float) -> None:
    t_end = time.monotonic() + timeout_s
    while time.monotonic() < t_end:
        if log.exists() and text in log.read_text(errors="replace"):
            return
        time.sleep(0.2)
    raise SystemExit(f"error: {log.name}: no {text!r} within {timeout_s:g} s")


def stop(procs: list[subprocess.Popen[bytes]]) -> None:
    for p in procs:
        if p.poll() is None:
            os.killpg(p.pid, signal.SIGTERM)
    for p in procs:
        try:
            p.wait(10)
        except subprocess.TimeoutExpired:
            os.killpg(p.pid, signal.SIGKILL)
            p.wait()


def measure(
    kind: str, bin_path: Path, out: Path, duration_s: float = 4.0, agent_args: tuple[str, ...] = ()
) -> dict[str, Any]:
    """Fly the three (``agent_args`` added to each agent); the figures of the module docstring."""
    out.mkdir(parents=True, exist_ok=True)
    src = out / "start_sync.toml"
    src.write_text(scenario_text(duration_s))
    sc = load_scenario(src, airframes=False)
    ids = [v.vehicle_id for v in sc.vehicles]
    instances = free_px4_instances(3) if kind == "px4-sih" else [0, 1, 2]
    children = autopilot_children(kind, bin_path, sc.world,
                                  [(v.vehicle_id, v.start_enu_m) for v in sc.vehicles],
                                  instances, out, GCS_PORT)  # fmt: skip
    gcs = Gcs(GCS_PORT)
    autopilots: list[subprocess.Popen[bytes]] = []
    agents: dict[int, subprocess.Popen[bytes]] = {}
    slow = kind == "ardupilot-sitl"
    try:
        for ch in children:  # booted one after the other: each at its own moment
            ch.cwd.mkdir(parents=True, exist_ok=True)
            log = out / f"{ch.name}.log"
            autopilots.append(start(list(ch.cmd), log, ch.cwd, dict(os.environ, **dict(ch.env))))
            wait_text(log, READY_TEXT[kind], 120.0)
            time.sleep(BOOT_GAP_S)
        for i, (vid, ch) in enumerate(zip(ids, children, strict=True)):
            cmd = [sys.executable, "-m", "mavformation.cli", "agent", str(src),
                   "--vehicle-id", str(vid), "--api-port", str(ch.api_port),
                   "--autopilot", AGENT_AUTOPILOT[kind], "--swarm", "start-sync",
                   "--out", str(out / "agents"), "--clock-wait-s", "120" if slow else "60",
                   "--neighbour-wait-s", "120",
                   "--zenoh-listen", f"tcp/127.0.0.1:{7450 + i}"]  # fmt: skip
            for j in range(i):
                cmd += ["--zenoh-connect", f"tcp/127.0.0.1:{7450 + j}"]
            agents[vid] = start(cmd + list(agent_args), out / f"agent_{vid}.log")
        rcs = {vid: a.wait(timeout=400) for vid, a in agents.items()}
    finally:
        stop(list(agents.values()))
        stop(autopilots)
        gcs.close()
    texts = {vid: (out / f"agent_{vid}.log").read_text(errors="replace") for vid in ids}
    if any(rcs.values()):
        raise SystemExit(f"error: agents exited {rcs}; see {out}/agent_*.log")
    clocks = {vid: next(json.loads(ln)["clock"] for ln in texts[vid].splitlines()
                        if ln.startswith("{") and '"clock"' in ln) for vid in ids}  # fmt: skip
    t0s = {c["t0_unix_s"] for c in clocks.values()}
    if len(t0s) != 1:
        raise SystemExit(f"error: the agents took different t0s {t0s}")
    (t0,) = t0s
    boots = {vid: gcs.boot_unix_s(vid, t0) for vid in ids}
    starts = {vid: boots[vid] + clocks[vid]["mission_start_s"] for vid in ids}
    spread_ms = (max(starts.values()) - min(starts.values())) * 1e3
    return {
        "vehicles": kind,
        "binary": str(bin_path),
        "boots_after_first_s": {v: round(boots[v] - min(boots.values()), 3) for v in ids},
        "start_vs_t0_ms": {v: round((starts[v] - t0) * 1e3, 2) for v in ids},
        "spread_ms": round(spread_ms, 2),
        "offset_uncertainty_ms": {v: round(clocks[v]["uncertainty_s"] * 1e3, 3) for v in ids},
        "load_1min": round(os.getloadavg()[0], 1),
        "measured_utc": time.strftime("%Y-%m-%d %H:%M", time.gmtime()),
    }


def write_doc(res: dict[str, Any]) -> None:
    doc = json.loads(DOC_JSON.read_text()) if DOC_JSON.exists() else {}
    doc[res["vehicles"]] = res
    DOC_JSON.write_text(json.dumps(doc, indent=1, sort_keys=True) + "\n")
    rows = [
        "| vehicles | boots after the first [s] | start - t0 [ms] | spread [ms] | offset "
        "+- [ms] | load (1 min) | measured (UTC) |",
        "| --- | --- | --- | --- | --- | --- | --- |",
    ]
    for kind in sorted(doc):
        r = doc[kind]

        def vals(key: str, r: dict[str, Any] = r) -> str:
            return ", ".join(str(r[key][v]) for v in sorted(r[key], key=int))

        rows.append(f"| {kind} | {vals('boots_after_first_s')} | {vals('start_vs_t0_ms')} | "
                    f"{r['spread_ms']} | {vals('offset_uncertainty_ms')} | {r['load_1min']} | "
                    f"{r['measured_utc']} |")  # fmt: skip
    text = DOC_MD.read_text()
    block = "<!-- start-sync begin -->\n" + "\n".join(rows) + "\n<!-- start-sync end -->"
    new, n = re.subn(
        r"<!-- start-sync begin -->.*?<!-- start-sync end -->", block, text, flags=re.S
    )
    if n != 1:
        raise SystemExit(f"error: {DOC_MD}: no start-sync markers")
    DOC_MD.write_text(new)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--vehicles", choices=("px4-sih", "ardupilot-sitl"), required=True)
    p.add_argument("--bin", default=None, help="the autopilot binary (or MAVFORMATION_*_BIN)")
    p.add_argument("--out", type=Path, default=REPO / "runs" / "start_sync")
    p.add_argument("--doc", action="store_true", help="write docs/start_sync.json and the table")
    a = p.parse_args()
    flag, env = (("--px4-bin", "MAVFORMATION_PX4_BIN") if a.vehicles == "px4-sih"
                 else ("--arducopter-bin", "MAVFORMATION_ARDUCOPTER_BIN"))  # fmt: skip
    bin_path = check_binary(a.bin, flag, env).resolve()
    ensure_netns([sys.executable, *sys.argv])
    res = measure(a.vehicles, bin_path, (a.out / a.vehicles).resolve())
    print(json.dumps(res))
    if a.doc:
        write_doc(res)


if __name__ == "__main__":
    main()
