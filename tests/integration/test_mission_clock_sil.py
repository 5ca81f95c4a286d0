"""One agreed mission clock on real processes (issue 14): three sim-vehicles processes booted
seconds apart, three agents started with no clock flag agree on t = 0 over Zenoh and map it into
their vehicles' boot clocks by TIMESYNC. The start instants are measured from the vehicles'
own streams: a ground station hears every LOCAL_POSITION_NED (time_boot_ms, arrival); a
vehicle's boot instant on the wall clock is the earliest arrival minus its time_boot_ms (loopback
delivery is sub-millisecond), and its mission start is that instant plus the mission_start_s its
agent took."""

from __future__ import annotations

import json
import time
from pathlib import Path
from types import SimpleNamespace

import pytest

from mavformation.launch.swarm import vehicle_spec
from mavformation.scenario.load import load_scenario

pytestmark = pytest.mark.integration

START_SPREAD_S = 0.020  # issue 14's target: the vehicles start within 20 ms of each other


@pytest.mark.parametrize(
    ("boot_gaps_s", "boot_ages_s"),
    [
        ((0.0, 2.0, 1.5), (0.0, 0.0, 0.0)),  # vehicle 2 boots 2 s after 1, vehicle 3 1.5 s after 2
        # Up to 60 s apart without waiting: sim-vehicles --boot-age-s reports the clock of a
        # vehicle booted that long before its process started (vehicle 1: 60 s, 2: 30 s).
        ((0.0, 0.5, 0.5), (60.0, 30.0, 0.0)),
    ],
    ids=["booted_3.5s_apart", "booted_60s_apart"],
)
def test_vehicles_booted_apart_start_within_20_ms(
    tmp_path: Path,
    sil: SimpleNamespace,
    boot_gaps_s: tuple[float, float, float],
    boot_ages_s: tuple[float, float, float],
) -> None:
    src = sil.hover_toml(tmp_path / "hover_line3.toml", spacing_m=1.5, d_m=1.0, duration_s=3.0)
    sc = load_scenario(src)
    ports = sil.port_block(41)
    mono_to_unix_s = time.time() - time.monotonic()
    gcs = sil.GcsListener(ports.gcs_port)
    procs = sil.Procs()
    agents = {}
    try:
        for i, (vid, gap) in enumerate(zip((1, 2, 3), boot_gaps_s, strict=True)):
            time.sleep(gap)  # the boot gap itself is what is under test
            spec = vehicle_spec(sc, 0.0)
            spec["vehicles"] = [v for v in spec["vehicles"] if v["sysid"] == vid]
            path = tmp_path / f"vehicle_{vid}.json"
            path.write_text(json.dumps(spec))
            age = ("--boot-age-s", str(boot_ages_s[i]))
            v = procs.start(f"sim-{vid}", sil.vehicles_cmd(path, ports, extra=age),
                            tmp_path / f"sim{vid}.log", tier=1)  # fmt: skip
            sil.wait_ready(v)
            assert i == 0 or gcs.messages(vid - 1, "LOCAL_POSITION_NED")
        for i, vid in enumerate((1, 2, 3)):
            cmd = [
                sil.PY, "-m", "mavformation.cli", "agent", str(src), "--vehicle-id", str(vid),
                "--api-port", str(ports.api_port_base + i), "--swarm", "it-clock",
                "--out", str(tmp_path / "agents"), "--zenoh-listen", ports.zenoh_endpoint(i),
            ]  # fmt: skip
            for j in range(i):
                cmd += ["--zenoh-connect", ports.zenoh_endpoint(j)]
            agents[vid] = procs.start(f"agent-{vid}", cmd, tmp_path / f"agent{vid}.log")
        rcs = {vid: a.popen.wait(timeout=60) for vid, a in agents.items()}
    finally:
        procs.stop_all()
        gcs.close()
    texts = {vid: a.text() for vid, a in agents.items()}
    assert rcs == {1: 0, 2: 0, 3: 0}, texts
    clocks, starts, boots = {}, {}, {}
    for vid, text in texts.items():
        (clock,) = [json.loads(ln)["clock"] for ln in text.splitlines() if '"clock"' in ln]
        clocks[vid] = clock
        lpos = gcs.messages(vid, "LOCAL_POSITION_NED")
        boot_unix_s = min(h.t_s + mono_to_unix_s - h.msg.time_boot_ms / 1e3 for h in lpos)
        boots[vid] = boot_unix_s
        starts[vid] = boot_unix_s + clock["mission_start_s"]
        done = next(json.loads(ln) for ln in text.splitlines() if '"done"' in ln)
        # the whole mission, flown or missed (a loaded machine skips control steps)
        assert done["steps"] + done["own_missed"] >= sc.duration_s / sc.controller.ts_s
    assert len({c["t0_unix_s"] for c in clocks.values()}) == 1
    t0 = clocks[1]["t0_unix_s"]
    spread_s = max(starts.values()) - min(starts.values())
    mission_starts = {vid: round(c["mission_start_s"], 3) for vid, c in clocks.items()}
    print(f"boots after vehicle 1's {[round(boots[v] - boots[1], 3) for v in (2, 3)]} s; "
          f"mission_start_s on each vehicle's clock {mission_starts}; start vs agreed t0 "
          f"{ {v: round((s - t0) * 1e3, 2) for v, s in starts.items()} } ms; spread "
          f"{spread_s * 1e3:.2f} ms; offsets +- "
          f"{ {v: round(c['uncertainty_s'] * 1e3, 2) for v, c in clocks.items()} } ms")  # fmt: skip
    # the vehicles' streams say they booted apart (at least the gaps slept plus the boot ages'
    # differences; each process takes its own time to start)
    for a, b in ((1, 2), (2, 3)):
        gap_s = boot_gaps_s[b - 1] + boot_ages_s[a - 1] - boot_ages_s[b - 1]
        assert boots[b] - boots[a] >= gap_s
    assert spread_s <= START_SPREAD_S
    assert all(abs(s - t0) <= START_SPREAD_S for s in starts.values())


def test_agents_of_one_host_agree_through_their_shared_session(
    tmp_path: Path, sil: SimpleNamespace
) -> None:
    """One host, three agents on one Zenoh session (their votes reach each other locally), no
    clock flag: one agreed t0, every vehicle flies the whole mission."""
    src = sil.hover_toml(tmp_path / "hover_line3.toml", spacing_m=1.5, d_m=1.0, duration_s=3.0)
    sc = load_scenario(src)
    ports = sil.port_block(42)
    spec = sil.write_spec(sc, tmp_path / "vehicles.json", 0.0)
    procs = sil.Procs()
    try:
        v = procs.start("sim", sil.vehicles_cmd(spec, ports), tmp_path / "sim.log", tier=1)
        sil.wait_ready(v)
        cmd = [
            sil.PY, "-m", "mavformation.cli", "agent", str(src), "--vehicle-ids", "1,2,3",
            "--api-ports", ",".join(str(ports.api_port_base + i) for i in range(3)),
            "--swarm", "it-clock-host", "--out", str(tmp_path / "agents"),
            "--zenoh-listen", ports.zenoh_endpoint(0),
        ]  # fmt: skip
        host = procs.start("host", cmd, tmp_path / "host.log")
        rc = host.popen.wait(timeout=60)
    finally:
        procs.stop_all()
    text = host.text()
    assert rc == 0, text[-3000:]
    lines = [json.loads(ln) for ln in text.splitlines() if ln.startswith("{")]
    clocks = {d["vehicle"]: d["clock"] for d in lines if "clock" in d}
    assert sorted(clocks) == [1, 2, 3]
    assert len({c["t0_unix_s"] for c in clocks.values()}) == 1
    done = {d["vehicle"]: d for d in lines if d.get("done")}
    n_steps = sc.duration_s / sc.controller.ts_s  # flown or missed (a loaded machine skips some)
    assert all(done[v]["steps"] + done[v]["own_missed"] >= n_steps for v in (1, 2, 3))
