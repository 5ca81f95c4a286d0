"""A Zenoh intruder changes nothing: spoofed payloads are dropped and counted.

paper_fig9b through ``mavformation swarm --lockstep`` while a Zenoh peer of the test's own,
connected to agent 1's endpoint only, puts at 50 Hz for the whole run:
- on vehicle 2's key a payload whose sender id says 3, placed right next to vehicle 1;
- on vehicle 1's key (the neighbour vehicle 2's rule avoids) a payload from "3", next to vehicle 2;
- on both keys a payload with the right sender but version byte 2 (byte 2 of a valid v1 payload
  patched), next to the other vehicle.
Each has a sequence number far above the real ones, so an accepted spoof would also shadow the
real states (out_of_order) and the constrained vehicle 2 would be pushed off its slot. The run
must still equal the offline run, with the exact solver to the telemetry's 1e-6 m (as without the
intruder, test_swarm_lockstep.py),
and the agents' bus counters must show the drops (``key_mismatch``, ``version``).
"""

from __future__ import annotations

import threading
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from mavformation.adapters.zenoh import wire
from mavformation.agent.ports import NeighbourState

pytestmark = [pytest.mark.integration, pytest.mark.timeout(180)]

RATE_HZ = 50.0


def test_spoofed_payloads_change_nothing(
    tmp_path: Path, offline_fig9b_exact: Path, sil: SimpleNamespace
) -> None:
    ports = sil.port_block(4)
    swarm = "it-spoof"
    out = tmp_path / "sil"
    # the exact solver: with the intruder's payloads dropped the run is the offline one exactly
    cmd, how = sil.swarm_cli_cmd(sil.FIG9B, out, ports, swarm, lockstep=True, sets=sil.EXACT)
    tap = sil.ZenohTap(swarm, [ports.zenoh_endpoint(0)])
    stop = threading.Event()
    sent = {"rounds": 0, "during_mission": 0}
    zero = np.zeros(3)

    def intrude() -> None:
        seq = 1 << 30
        while not stop.wait(1.0 / RATE_HZ):
            seq += 1
            v1, v2 = tap.state(1), tap.state(2)
            t = v1.t_s if v1 is not None else 0.0
            p1 = v1.pos_enu_m if v1 is not None else np.array([0.0, 2.0, 2.0])
            p2 = v2.pos_enu_m if v2 is not None else np.array([-2.6, 3.5, 2.0])
            near1, near2 = p1 + [0.0, 0.3, 0.0], p2 - [0.0, 0.3, 0.0]
            k1, k2 = wire.state_key(swarm, 1), wire.state_key(swarm, 2)
            tap.put(k2, wire.encode_state(NeighbourState(3, t, near1, zero, seq)))
            tap.put(k1, wire.encode_state(NeighbourState(3, t, near2, zero, seq)))
            for key, vid, pos in ((k1, 1, near2), (k2, 2, near1)):
                bad = bytearray(wire.encode_state(NeighbourState(vid, t, pos, zero, seq)))
                bad[2] = wire.VERSION + 1
                tap.put(key, bytes(bad))
            sent["rounds"] += 1
            if v1 is not None:
                sent["during_mission"] += 1

    intruder = threading.Thread(target=intrude, name="intruder", daemon=True)
    intruder.start()
    try:
        rc, wall_s = sil.run_bounded(cmd, tmp_path / "swarm.log", timeout_s=120)
    finally:
        stop.set()
        intruder.join(timeout=5)
        tap.close()
    print(
        f"ran: {how}; exit {rc} after {wall_s:.1f} s; intruder: {sent['rounds']} rounds of 4"
        f" payloads at {RATE_HZ:.0f} Hz, {sent['during_mission']} while the swarm flew"
    )
    assert rc == 0, (tmp_path / "swarm.log").read_text()
    assert sent["during_mission"] >= 50  # at least a second of intrusion during the flight

    diff_m, only = sil.compare_runs(offline_fig9b_exact, out / "telemetry.csv")
    print(
        f"with the intruder, lockstep vs offline: max |position difference| {diff_m * 1e3:.3f} mm"
    )
    assert not only
    assert diff_m <= sil.EXACT_EQUAL_M

    totals = {"key_mismatch": 0, "version": 0}
    for vid in (1, 2, 3):
        log = sil.read_agent_log(out / f"agent_{vid}.log")
        assert log.done is not None and log.done["misses"] == 0, log.done
        assert log.bus is not None, log.text[-5:]
        drops = {k: v for k, v in log.bus.items() if v and k != "accepted"}
        print(f"agent {vid}: accepted {log.bus['accepted']}, dropped {drops}")
        for k in totals:
            totals[k] += log.bus[k]
        # Nothing else went wrong on the bus: a shadowing spoof would show as out_of_order.
        assert log.bus["out_of_order"] == 0
        assert log.bus["own_id"] == 0
    agent1 = sil.read_agent_log(out / "agent_1.log").bus
    assert agent1 is not None
    assert agent1["key_mismatch"] > 0 and agent1["version"] > 0  # the intruder's peer
    assert totals["key_mismatch"] > 0 and totals["version"] > 0
