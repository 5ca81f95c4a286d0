"""A ground station takes vehicle 2 away from its agent in flight (the vehicle leaves OFFBOARD).

Three vehicles hover in a line (test_failures.py's layout), agents as Zenoh peers. At mission
t = 3 s a GCS on the vehicles' GCS port sends vehicle 2 MAV_CMD_DO_SET_MODE to AUTO.LAND, as a
pilot or a failsafe would switch it. Asserted (agent_process.py, exit status 5): agent 2 notices
from the next HEARTBEAT (1 Hz), says so, stops commanding and exits 5 without re-engaging or
handing back (the vehicle is still landing after the agent has gone); agents 1 and 3 fly on to
the end of the mission and exit 0.
"""

from __future__ import annotations

import time
from pathlib import Path
from types import SimpleNamespace

import pytest
from pymavlink.dialects.v20 import common as mavlink

from mavformation.scenario.load import load_scenario

pytestmark = [pytest.mark.integration, pytest.mark.timeout(120)]

LEAD_S = 5.5
PX4_LAND = (4, 6)  # AUTO.LAND: main 4, sub 6
EXIT_LEFT_OFFBOARD = 5
NOTICE_BOUND_S = 1.0 + 0.5 + 0.5  # the next heartbeat (1 Hz) + a state wait + scheduling
# The mission ends 3 s after the notice's bound: agents 1 and 3 fly on past agent 2's exit, and
# vehicle 2's 1 Hz heartbeats from 0.5 s after it (at least two) show it still landing.
TAKE_AT_S = 3.0
END_S = TAKE_AT_S + NOTICE_BOUND_S + 3.0


def test_agent_stops_when_its_vehicle_is_taken_away(tmp_path: Path, sil: SimpleNamespace) -> None:
    src = sil.hover_toml(tmp_path / "hover_line3.toml", spacing_m=1.1, d_m=1.0, duration_s=END_S)
    sc = load_scenario(src)
    ports = sil.port_block(10)
    out = tmp_path / "run"
    spec = sil.write_spec(sc, tmp_path / "vehicles.json", LEAD_S)
    procs = sil.Procs()
    gcs = sil.GcsListener(ports.gcs_port)
    try:
        vehicles = procs.start(
            "sim-vehicles", sil.vehicles_cmd(spec, ports), out / "sim.log", tier=1
        )
        sil.wait_ready(vehicles)
        eps = tuple(ports.zenoh_endpoint(i) for i in range(3))
        agents = {}
        for i, v in enumerate(sc.vehicles):
            cmd = sil.agent_cmd(
                src, v.vehicle_id, ports.api_port_base + i, "it-takeover", out, LEAD_S,
                listen=(eps[i],), connect=tuple(e for e in eps if e != eps[i]),
            )  # fmt: skip
            agents[v.vehicle_id] = procs.start(
                f"agent_{v.vehicle_id}", cmd, out / f"agent_{v.vehicle_id}.log"
            )

        def mission_t() -> float:
            t = gcs.vehicle_time_s(2)
            return -1e9 if t is None else t - LEAD_S

        sil.wait_until(lambda: mission_t() >= TAKE_AT_S, 40, f"mission t = {TAKE_AT_S} s")
        mav = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)
        msg = mav.command_long_encode(
            2, 1, mavlink.MAV_CMD_DO_SET_MODE, 0,
            mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, PX4_LAND[0], PX4_LAND[1], 0, 0, 0, 0,
        )  # fmt: skip
        taken = time.monotonic()
        gcs.sock.sendto(msg.pack(mav), ("127.0.0.1", ports.gcs_local_base + 1))
        sil.wait_until(lambda: agents[2].popen.poll() is not None, 10, "agent 2 exits")
        rc2 = agents[2].popen.returncode
        noticed_s = time.monotonic() - taken
        alive_13 = {vid: agents[vid].alive() for vid in (1, 3)}
        sil.wait_until(lambda: all(a.popen.poll() is not None for a in agents.values()), 40, "end")
        after = gcs.messages(2, "HEARTBEAT", taken + noticed_s + 0.5)
        modes_after = {sil.px4_main_mode(h.msg.custom_mode) for h in after}
        codes = {vid: a.popen.returncode for vid, a in agents.items()}
        log2 = agents[2].text()
    finally:
        gcs.close()
        procs.stop_all()
    print(f"vehicle 2 set to AUTO.LAND at mission t = {TAKE_AT_S} s; agent 2 exited {rc2} "
          f"{noticed_s:.2f} s later; agents 1, 3 alive then: {alive_13}; exit codes {codes}; "
          f"vehicle 2's modes after: {sorted(modes_after)}")  # fmt: skip
    assert rc2 == EXIT_LEFT_OFFBOARD and "left offboard" in log2, log2[-500:]
    assert noticed_s <= NOTICE_BOUND_S
    assert all(alive_13.values())
    assert codes[1] == 0 and codes[3] == 0
    assert modes_after == {PX4_LAND}  # not handed back to hold, not re-engaged
