"""Issue 5's soak: 10 vehicles in formation for 120 s in real time through the whole SIL stack.

tools/scenarios/grid_10.toml (a 2 x 5 grid, 2 m apart, rules between neighbours within 3 m, a
straight leg then a 45 deg turn) flown by ``run_swarm`` for 120 s: one sim-vehicles process, ten
agents, Zenoh peers, MAVLink over UDP. Asserted: no process crashes (every agent reports its
end and the launcher returns 0), every agent accounts for every 20 ms step of the mission
(solved or counted missed), every vehicle tracks its slot, no two vehicles come within two
protection radii, and every
process's resident memory is flat over the second half of the flight (every process up, mission
time between SOAK_S / 2 and SOAK_S - END_MARGIN_S: start-up and the end of the mission, hand-back
and final reports, allocate once and are not a leak). Deadline misses are counted and printed,
not asserted: they measure this machine.

Memory bound: a leak of one step's report (~1 KB) per step at 50 Hz is ~3 MiB a minute per
agent; MEM_BOUND_MIB = 2 MiB over the second half (~55 s) catches anything of >= ~0.7 KB a
step, above the allocator's noise (measured: flat within 0.32 MiB, README soak figures). The
agents' latency record is bounded (a 65536-sample deque: 21 min at 50 Hz, ~0.2 MiB here).
"""

from __future__ import annotations

import json
import os
import threading
from pathlib import Path
from types import SimpleNamespace

import pytest

from mavformation.launch.procstat import newest_mission_t, rss_mib
from mavformation.launch.swarm import run_swarm
from mavformation.scenario.load import load_scenario

# Opt-in (`make soak-test`): two and a half minutes of the suite's time.
pytestmark = pytest.mark.skipif(
    os.environ.get("MAVFORMATION_SOAK") != "1",
    reason="the 120 s soak runs with MAVFORMATION_SOAK=1 (make soak-test)",
)

SOAK_S = 120.0
MEM_BOUND_MIB = 2.0
STEP_S = 0.02
TRACK_BOUND_M = 0.25
# Agents report their mission time once a second; the last report before the mission's end is at
# SOAK_S - 1 s at the latest, and the hand-back starts at SOAK_S.
END_MARGIN_S = 2.0


@pytest.mark.integration
@pytest.mark.timeout(400)
def test_ten_vehicles_for_120_s_in_real_time(tmp_path: Path, sil: SimpleNamespace) -> None:
    sc = load_scenario(sil.SCENARIOS / "grid_10.toml", [f"duration_s={SOAK_S}"])
    ports = sil.port_block(8)
    out = tmp_path / "run"
    samples: list[dict[int, float]] = []
    sample_t: list[float] = []  # mission time at each sample (-1 before the first report)
    stop = threading.Event()

    names: dict[int, str] = {}

    def sample() -> None:
        while not stop.wait(1.0):
            sample_t.append(newest_mission_t(out))
            samples.append(rss_mib(str(out)))
            for pid in samples[-1].keys() - names.keys():
                try:
                    cmd = Path(f"/proc/{pid}/cmdline").read_bytes().split(b"\0")
                    names[pid] = " ".join(c.decode() for c in cmd[1:5])
                except OSError:
                    names[pid] = "?"

    th = threading.Thread(target=sample, daemon=True)
    th.start()
    try:
        rc = run_swarm(sc, ports.swarm_options(out, "it-soak", progress=False))
    finally:
        stop.set()
        th.join(timeout=5)
    summary = json.loads((out / "summary.json").read_text())
    done = {}
    for log in sorted(out.glob("agent_*.log")):
        for line in log.read_text().splitlines():
            if '"done": true' in line:
                d = json.loads(line)
                done[d["vehicle"]] = d
    steps = sum(d["steps"] for d in done.values())
    missed = sum(d["own_missed"] for d in done.values())
    lat = [d["latency_ms"] for d in done.values() if d["latency_ms"].get("n")]
    full = max((len(s) for s in samples), default=0)
    half = [  # every process up, the second half of the mission's flight
        s
        for t, s in zip(sample_t, samples, strict=True)
        if full and len(s) == full and SOAK_S / 2 <= t <= SOAK_S - END_MARGIN_S
    ]
    growth = {pid: half[-1][pid] - half[0][pid] for pid in half[0] if pid in half[-1]}
    print(
        f"soak: {len(sc.vehicles)} vehicles, {SOAK_S:.0f} s, rc {rc}; {steps} steps solved, "
        f"{missed} missed ({100.0 * missed / max(steps + missed, 1):.2f} %); latency p50 "
        f"{max(x['p50_ms'] for x in lat):.1f} ms (worst agent), p99 "
        f"{max(x['p99_ms'] for x in lat):.1f} ms; {full} processes sampled {len(samples)} "
        f"times; RSS growth over the last {len(half)} s: max "
        f"{max(growth.values(), default=float('nan')):.2f} MiB (bound {MEM_BOUND_MIB}: "
        f"{names.get(max(growth, key=lambda p: growth[p]), '?') if growth else '-'}); "
        f"max RSS {max(max(s.values()) for s in samples if s):.1f} MiB; min separation "
        f"{min(summary['min_separation_m'].values()):.3f} m"
    )
    assert rc == 0
    assert sorted(done) == [v.vehicle_id for v in sc.vehicles], "an agent did not end cleanly"
    for vid, d in done.items():  # every step of the mission solved or counted missed
        accounted = d["steps"] + d["own_missed"]
        assert SOAK_S / STEP_S * 0.98 <= accounted <= SOAK_S / STEP_S + 2, (vid, d)
    assert full == len(sc.vehicles) + 1  # ten agents and sim-vehicles, all up together
    assert len(half) >= 30, "too few memory samples over the second half of the flight"
    assert max(growth.values()) <= MEM_BOUND_MIB, {names.get(p): g for p, g in growth.items()}
    assert min(summary["min_separation_m"].values()) > 2 * sc.protection_radius_m
    # and they flew the formation (the first soak found vehicles pinned at their starts: the
    # vehicles' loop starved its input while catching up ticks; tests/simulator/
    # test_runner_loaded.py). Offline the grid tracks within ~1 cm; 0.25 m allows real time.
    track = summary["max_tracking_error_m"]
    assert max(track.values()) <= TRACK_BOUND_M, track
