"""Issue 5, item 2: the agents' Zenoh sessions drop in flight and come back.

Three vehicles hover in a line along y (test_failures.py's layout: 1.1 m apart, D = [0, 1, 0]
between 1-2 and 2-3, vehicle 1 pulled 0.2 m toward vehicle 2 so its rule binds). The agents are
Zenoh clients of one router (``mavformation router``), as across hosts. At mission t = 4 s the
router is killed with SIGKILL: every session loses its only link, and no neighbour state flows.
At t = 8 s a new router starts on the same endpoint; the clients reconnect by themselves.

Asserted (docs/zenoh.md, agent.py's neighbour policy):
- during the outage every agent keeps flying (alive, status lines), reports its rule neighbours
  stale, and keeps them avoided: vehicle 1 keeps >= D - 3 cm from vehicle 2's true position
  (from the GCS stream);
- after the router returns, fresh states flow again within RECONNECT_BOUND_S (the clients' retry
  period) and the stale reports clear; the separation is back near D;
- the whole run exits 0 (agents end the mission normally).
"""

from __future__ import annotations

import json
import os
import signal
import time
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import numpy as np
import pytest

from mavformation.scenario.load import load_scenario

pytestmark = [pytest.mark.integration, pytest.mark.timeout(180)]

SPACING_M, D_M, PULL_M = 1.1, 1.0, 0.2
LEAD_S = 5.5
DROP_AT_S, BACK_AT_S, END_S = 4.0, 8.0, 16.0
SEP_TOL_M = 0.03
RECONNECT_BOUND_S = 5.0  # zenoh's connect retry: first retry after 1 s, backing off to 4 s


def _status(log: Path) -> list[dict[str, object]]:
    out = []
    for line in log.read_text().splitlines() if log.exists() else []:
        if line.startswith("{") and '"t_s"' in line and '"mode"' in line:
            out.append(json.loads(line))
    return out


def test_sessions_drop_and_come_back(tmp_path: Path, sil: SimpleNamespace) -> None:
    src = sil.hover_toml(
        tmp_path / "hover_line3.toml", spacing_m=SPACING_M, d_m=D_M, pull_m=PULL_M,
        duration_s=END_S,
    )  # fmt: skip
    sc = load_scenario(src)
    ports = sil.port_block(9)
    router_ep = ports.zenoh_endpoint(0)
    out = tmp_path / "run"
    out.mkdir()
    spec = sil.write_spec(sc, tmp_path / "vehicles.json", LEAD_S)
    procs = sil.Procs()
    gcs = sil.GcsListener(ports.gcs_port)
    router_cmd = [sil.PY, "-m", "mavformation.cli", "router", "--listen", router_ep]

    def start_router(name: str) -> Any:
        r = procs.start(name, router_cmd, out / f"{name}.log", tier=1)
        sil.wait_until(lambda: "listening" in r.text(), 20, f"{name} listening")
        return r

    def mission_t() -> float:
        t = gcs.vehicle_time_s(1)
        return -1e9 if t is None else t - LEAD_S

    try:
        router = start_router("router")
        vehicles = procs.start(
            "sim-vehicles", sil.vehicles_cmd(spec, ports), out / "sim.log", tier=1
        )
        sil.wait_ready(vehicles)
        agents = {}
        for i, v in enumerate(sc.vehicles):
            cmd = sil.agent_cmd(
                src, v.vehicle_id, ports.api_port_base + i, "it-session-drop", out, LEAD_S,
                connect=(router_ep,), mode="client",
            )  # fmt: skip
            agents[v.vehicle_id] = procs.start(
                f"agent_{v.vehicle_id}", cmd, out / f"agent_{v.vehicle_id}.log"
            )
        sil.wait_until(lambda: mission_t() >= DROP_AT_S, 40, f"mission t = {DROP_AT_S} s")
        os.kill(router.pid, signal.SIGKILL)
        drop_wall = time.monotonic()
        sil.wait_until(lambda: mission_t() >= BACK_AT_S, 30, f"mission t = {BACK_AT_S} s")
        alive_in_outage = {vid: a.alive() for vid, a in agents.items()}
        stale_in_outage = {vid: _status(a.log)[-1]["stale"] for vid, a in agents.items()}
        start_router("router_2")
        back_wall = time.monotonic()
        sil.wait_until(
            lambda: all(a.popen.poll() is not None for a in agents.values()), 60, "the agents end"
        )
        codes = {vid: a.popen.returncode for vid, a in agents.items()}
        lpos = gcs.messages(2, "LOCAL_POSITION_NED")
        start2 = np.array(sc.vehicles[1].start_enu_m)
        y2 = np.array([[h.msg.time_boot_ms / 1000 - LEAD_S, start2[1] + h.msg.x] for h in lpos])
    finally:
        gcs.close()
        procs.stop_all()
    print(f"router killed at t = {DROP_AT_S} s (wall {drop_wall:.1f}), back at t = {BACK_AT_S} "
          f"s (wall {back_wall:.1f}); alive in the outage {alive_in_outage}, stale reported "
          f"{stale_in_outage}; exit codes {codes}")  # fmt: skip
    assert all(alive_in_outage.values())
    assert stale_in_outage == {1: [2], 2: [1, 3], 3: [2]}
    assert codes == {1: 0, 2: 0, 3: 0}
    # When did fresh states come back? The first status line after the return with nothing stale.
    for vid, a in agents.items():
        st = _status(a.log)
        fresh = [s for s in st if float(s["t_s"]) > BACK_AT_S and not s["stale"]]  # type: ignore[arg-type]
        assert fresh, f"agent {vid}: its neighbours never came back"
        back_after = float(fresh[0]["t_s"]) - BACK_AT_S  # type: ignore[arg-type]
        print(f"agent {vid}: neighbours fresh again {back_after:.1f} s after the router returned")
        assert back_after <= RECONNECT_BOUND_S
    tr = sil.read_tracks(out / "agent_1.csv")[1]
    sep = np.abs(np.interp(tr[:, 0], y2[:, 0], y2[:, 1]) - tr[:, 2])
    win = {
        "before": (tr[:, 0] > 2.0) & (tr[:, 0] < DROP_AT_S),
        "outage": (tr[:, 0] >= DROP_AT_S) & (tr[:, 0] < BACK_AT_S),
        "after": tr[:, 0] >= BACK_AT_S + RECONNECT_BOUND_S,
    }
    for name, m in win.items():
        print(f"1-2 y separation {name}: min {sep[m].min():.3f} m, max {sep[m].max():.3f} m")
    assert sep[tr[:, 0] > 2.0].min() >= D_M - SEP_TOL_M
    # (In the outage the silent neighbours' D grows to D + 1 m, and vehicle 1 backs off only
    # slowly: the violation at k+1 sets the L-inf slack, so the rest of the plan has no reason to
    # leave the band faster. README "Known limits".)
    assert abs(float(np.median(sep[win["after"]])) - D_M) <= 0.05  # back at the rule's D
