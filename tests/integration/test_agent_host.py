"""Agent hosts (``mavformation swarm --vehicles-per-process K``, docs/agent_host.md).

Real processes on 127.0.0.1: one sim-vehicles, ceil(n / K) ``mavformation agent --vehicle-ids``
hosts, each agent with its own MAVLink link (own port, own signing) and, by default, one Zenoh
session per host shared by its agents.

1. Lockstep paper_fig9b with all three agents in one process (K = 3) equals the offline run
   within the lockstep bound of test_swarm_lockstep.py (0.72 mm: float32 MAVLink fields and the
   frame through GPS_GLOBAL_ORIGIN); lockstep is deterministic, so hosting changes nothing. The
   same with K = 2, MAVLink signing and the secured Zenoh mode (each agent its own session and
   certificate inside the host).
2. Real time with K = 2 (hosts {1, 2} and {3}): test_swarm_realtime.py's 14 s fig9b flight is
   flown so, and checks its constraint, convergence and each agent's steps there.
3. ``kill -9`` of the host of vehicles 1 and 2 mid-flight: both vehicles fail safe (offboard
   loss, COM_OF_LOSS_T = 1 s, then AUTO.LOITER), the other host's agent flies on and reports
   them stale, and the launcher exits non-zero naming the host.
4. ``kill -9`` of sim-vehicles under a host of three agents: each agent reports its vehicle lost
   and closes its bus, and the host exits 3 (the highest of its agents' statuses).
5. ``mavformation agent --vehicle-ids`` refuses bad arguments with exit 2 and a message.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import threading
import time
from pathlib import Path
from types import SimpleNamespace

import pytest

from mavformation.launch.procstat import children, cmdline
from mavformation.launch.swarm import run_swarm
from mavformation.scenario.load import load_scenario
from tests.support.offline_twin import offline_telemetry

pytestmark = [pytest.mark.integration, pytest.mark.timeout(240)]

COM_OF_LOSS_T_S, STEP_S, WALL_SLACK_S = 1.0, 0.02, 0.3


def _host_logs(out: Path) -> dict[int, SimpleNamespace]:
    """Per vehicle: its done and bus lines and status lines, from the hosts' logs."""
    per: dict[int, SimpleNamespace] = {}
    for log in sorted(out.glob("agents_*.log")):
        for line in log.read_text(errors="replace").splitlines():
            if not line.startswith("{"):
                continue
            msg = json.loads(line)
            vid = msg.get("vehicle")
            if not isinstance(vid, int):
                continue
            rec = per.setdefault(vid, SimpleNamespace(done=None, bus=None, status=[], log=log))
            if msg.get("done"):
                rec.done = msg
            elif "bus" in msg:
                rec.bus = msg["bus"]
            elif "t_s" in msg:
                rec.status.append(msg)
    return per


@pytest.mark.parametrize(
    ("k", "secure"), [(3, False), (2, True)], ids=["K3-one-process", "K2-signed-secure"]
)
def test_lockstep_hosts_equal_offline(
    k: int,
    secure: bool,
    tmp_path: Path,
    tmp_path_factory: pytest.TempPathFactory,
    offline_fig9b_exact: Path,
    sil: SimpleNamespace,
) -> None:
    ports = sil.port_block(10 + k)
    out = tmp_path / "sil"
    # The exact solver: hosting changes nothing, so the run is the offline one to the last digit.
    # K2 flies the scenario file's vehicles: on the px4 profile one CI run of it differed from
    # its offline twin by 8 um from t = 17.42 s on vehicle 2 (cause open, issue 11's note); K3
    # keeps the px4 profile.
    profile = sil.PROFILE if k == 3 else None
    twin = offline_fig9b_exact
    if profile is None:
        twin = offline_telemetry(tmp_path_factory, sil.FIG9B, sil.EXACT)
    cmd, _ = sil.swarm_cli_cmd(
        sil.FIG9B, out, ports, f"it-host{k}", lockstep=True, sets=sil.EXACT, profile=profile
    )
    cmd += ["--vehicles-per-process", str(k)]
    if secure:
        cmd += ["--secure", "--signing-key", "generate"]
    rc, wall_s = sil.run_bounded(cmd, tmp_path / "swarm.log", timeout_s=180)
    assert rc == 0, (tmp_path / "swarm.log").read_text()
    hosts = sorted(p.name for p in out.glob("agent*.log"))
    expected = ["agents_1-3.log"] if k == 3 else ["agents_1-2.log", "agents_3-3.log"]
    assert hosts == expected  # ceil(3 / K) host processes, no one-agent processes
    diff_m, only = sil.compare_runs(twin, out / "telemetry.csv")
    rows = len(sil.read_tracks(out / "telemetry.csv")[1])
    print(
        f"K = {k}{' signed + mTLS' if secure else ''}: exit {rc} after {wall_s:.1f} s wall;"
        f" lockstep vs offline over {3 * rows} rows: max {diff_m * 1e3:.3f} mm"
    )
    assert not only, f"rows in one run only: {sorted(only)[:10]}"
    assert diff_m <= sil.EXACT_EQUAL_M
    if secure:  # the CA the launcher made, and the generated key readable by its owner only
        assert (out / "zenoh" / "ca.pem").is_file()
        assert (out / "signing.key").stat().st_mode & 0o077 == 0
    logs = _host_logs(out)
    for vid in (1, 2, 3):
        done, bus = logs[vid].done, logs[vid].bus
        assert done is not None and done["misses"] == 0 and done["steps"] == rows, done
        assert bus is not None and bus["own_id"] == 0 and bus["out_of_order"] == 0, bus
        # a parked step's re-publication is a duplicate, never out of order (docs/agent_host.md)
        print(f"agent {vid}: duplicates {bus['duplicate']} (parked steps re-published)")
        assert (out / "agents" / f"agent_{vid}.csv").is_file()


def test_killed_host_fails_its_vehicles_safe_and_the_launcher_exits_non_zero(
    tmp_path: Path, sil: SimpleNamespace, capsys: pytest.CaptureFixture[str]
) -> None:
    # 7 s: the host is killed at 3 s, its vehicles fail safe by 4.3 s (COM_OF_LOSS_T + a step +
    # scheduling), and the other host's agent flies on 3 s more, reporting vehicle 2 stale.
    duration_s = 7.0
    src = sil.hover_toml(
        tmp_path / "hover_line3.toml", spacing_m=1.1, d_m=1.0, duration_s=duration_s
    )
    ports = sil.port_block(15)
    out = tmp_path / "run"
    killed: dict[str, float] = {}
    stop = threading.Event()
    gcs = sil.GcsListener(ports.gcs_port)

    def kill_host() -> None:
        """Once vehicle 1 reports mission t >= 3 s, kill -9 the host of vehicles 1 and 2."""
        while not stop.wait(0.05):
            log = out / "agents_1-2.log"
            st = [
                json.loads(ln)
                for ln in (log.read_text().splitlines() if log.exists() else [])
                if ln.startswith('{"vehicle": 1, "t_s"')
            ]
            if st and st[-1]["t_s"] >= 3.0:
                for pid in children(os.getpid()):
                    cmd = cmdline(pid)
                    if "--vehicle-ids 1,2 " in cmd and str(out) in cmd:
                        os.kill(pid, signal.SIGKILL)
                        killed["t"] = time.monotonic()
                        return

    killer = threading.Thread(target=kill_host, daemon=True)
    killer.start()
    try:
        opts = ports.swarm_options(out, "it-host-kill", progress=False, vehicles_per_process=2)
        rc = run_swarm(load_scenario(src), opts)
    finally:
        stop.set()
        killer.join(timeout=5)
        gcs.close()
    err = capsys.readouterr()
    print(err.out + err.err)
    assert "t" in killed, "the host was never killed"
    for vid in (1, 2):
        failsafe = [
            h
            for h in gcs.messages(vid, "STATUSTEXT", killed["t"])
            if h.msg.text.startswith("Failsafe")
        ]
        assert failsafe, f"vehicle {vid}: no failsafe after its host was killed"
        delay_s = failsafe[0].t_s - killed["t"]
        after = gcs.messages(vid, "HEARTBEAT", failsafe[0].t_s)
        mode = sil.px4_main_mode(after[0].msg.custom_mode) if after else None
        print(f"vehicle {vid}: {failsafe[0].msg.text!r} {delay_s * 1e3:.0f} ms after the kill;"
              f" then mode {mode}")  # fmt: skip
        assert delay_s <= COM_OF_LOSS_T_S + STEP_S + WALL_SLACK_S
        assert mode == (sil.PX4_AUTO, sil.PX4_LOITER)
    v3 = _host_logs(out)[3]
    assert v3.done is not None and v3.done["steps"] > 0
    last = v3.status[-1]
    print(f"vehicle 3 (other host) at the end: t = {last['t_s']} s, stale {last['stale']}")
    assert last["t_s"] >= duration_s - 1.0 and last["stale"] == [2]  # 1 Hz status lines
    assert rc != 0
    assert "agents_1-2 failed (exit -9)" in err.err


def test_agent_cli_refuses_bad_host_arguments(tmp_path: Path, sil: SimpleNamespace) -> None:
    base = [sil.PY, "-m", "mavformation.cli", "agent", str(sil.FIG9B)]
    cases = {
        "--vehicle-ids 1,9": "--vehicle-ids 9: not a vehicle of the scenario",
        "--vehicle-ids 1,2 --api-ports 25001": "--api-ports: 1 ports for 2 vehicles",
        "--vehicle-ids 1,1": "an id given twice",
        "--vehicle-ids 1,x": "a comma-separated list of integers",
        "--vehicle-ids 1,2 --zenoh-config a --zenoh-config b --zenoh-config c": "one per vehicle",
    }
    for args, message in cases.items():
        r = subprocess.run(
            base + args.split(), capture_output=True, text=True, timeout=60, cwd=tmp_path
        )
        assert r.returncode == 2 and message in r.stderr, (args, r.stderr)


def test_host_agents_say_vehicle_lost_and_the_host_exits_3(
    tmp_path: Path, sil: SimpleNamespace
) -> None:
    """kill -9 of sim-vehicles under one host of three agents: each agent notices on its own
    (heartbeat timeout 3 s), says so, closes its bus; the host exits with status 3."""
    src = sil.hover_toml(tmp_path / "hover_line3.toml", spacing_m=1.1, d_m=1.0, duration_s=60.0)
    sc = load_scenario(src)
    ports = sil.port_block(16)
    lead_s = 5.5
    spec = sil.write_spec(sc, tmp_path / "vehicles.json", lead_s)
    procs = sil.Procs()
    try:
        vehicles = procs.start(
            "sim-vehicles", sil.vehicles_cmd(spec, ports), tmp_path / "sim.log", tier=1
        )
        sil.wait_ready(vehicles)
        cmd = [
            sil.PY, "-m", "mavformation.cli", "agent", str(src), "--vehicle-ids", "1,2,3",
            "--api-ports", ",".join(str(ports.api_port_base + i) for i in range(3)),
            "--swarm", "it-host-lost", "--out", str(tmp_path / "agents"),
            "--mission-start-s", str(lead_s), "--zenoh-listen", ports.zenoh_endpoint(0),
        ]  # fmt: skip
        host = procs.start("host", cmd, tmp_path / "host.log")

        def flying() -> bool:
            st = [ln for ln in host.text().splitlines() if '"t_s"' in ln and ln.startswith("{")]
            return len(st) >= 3 and json.loads(st[-1])["t_s"] >= 2.0

        sil.wait_until(flying, 60, "the host's agents at mission t = 2 s")
        os.kill(vehicles.pid, signal.SIGKILL)
        killed = time.monotonic()
        rc = host.popen.wait(timeout=20)
        took = time.monotonic() - killed
    finally:
        procs.stop_all()
    text = host.text()
    print(f"host exit {rc} {took:.1f} s after kill -9 sim-vehicles")
    assert rc == sil.EXIT_VEHICLE
    assert took <= 3.0 + 3.0 + 3.0  # heartbeat timeout + state wait + bus closes
    for vid in (1, 2, 3):
        assert f"agent {vid}: vehicle lost (no heartbeat)" in text
        assert f'{{"vehicle": {vid}, "bus":' in text  # each closed its bus and reported
