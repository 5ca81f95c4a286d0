"""Failures in a real-time SIL swarm: an agent killed mid-flight, then the vehicles' process.

Three vehicles hover in a line along y, starting 1.1 m apart (vehicle 1 at y = 0, 2 at 1.1, 3 at
2.2), D = [0, 1, 0] both ways between 1-2 and 2-3, QPs solved by DAQP. Vehicle 1's slot is 0.9 m
from vehicle 2's, so without its rule it would close in to 0.9 m (offline: 0.900 m); with it, it
is held at ~1 m (offline >= 0.991 m: the rows are soft), the constraint binding all along.
The test starts the processes itself, as ``mavformation swarm`` does (one sim-vehicles --spec,
one ``mavformation agent`` per vehicle, Zenoh peers), listens on the GCS port like a ground
station, and taps the Zenoh key space with a session of its own (which hears what the agents
hear from each other):

1. at mission t = 4 s, ``kill -9`` agent 2. Its vehicle must fail safe within COM_OF_LOSS_T
   (1 s) + one 20 ms step (docs/mavlink.md): STATUSTEXT "Failsafe: offboard setpoints lost ...",
   HEARTBEAT custom_mode leaves OFFBOARD for AUTO.LOITER (COM_OBL_ACT = 0, hold);
2. the other agents keep running (alive, status lines, vehicle 2 reported stale) and keep
   1 m - 3 cm (the real-time tolerance of test_swarm_realtime.py) from vehicle 2's last known
   position (the bus's conservative policy, docs/zenoh.md); vehicle 1's reference stays 10 cm
   inside that band. (Vehicle 2 itself flies its last attitude command until the failsafe, so
   it does not stay at its last known position: printed, see the report.)
3. at 8 s, ``kill -9`` sim-vehicles. Each agent must say "vehicle lost" and exit with status 3
   within the heartbeat timeout (3 s) + 3 s (its 0.5 s state wait, hand-back and bus close,
   bounded at 3 s).
Then the launcher: ``run_swarm`` with its sim-vehicles killed returns non-zero and says so.

Every case runs twice: on a clean network, and under issue 5's faults (20 % loss and 50 ms jitter
on each agent's received neighbour states, 10 % loss both ways on each MAVLink link through a UDP
relay). Under faults a heartbeat or the last setpoints before a kill may be lost, so the vehicle
and the agents may notice a little earlier (never later); the bounds say where.
"""

from __future__ import annotations

import os
import re
import signal
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import numpy as np
import pytest

from mavformation.launch.faults import FaultSpec
from mavformation.launch.procstat import children, cmdline
from mavformation.launch.swarm import run_swarm
from mavformation.scenario.load import load_scenario

pytestmark = [pytest.mark.integration, pytest.mark.timeout(180)]

SPACING_M, D_M, PULL_M = 1.1, 1.0, 0.2
LEAD_S = 5.5  # vehicle seconds before mission t = 0 (the launcher's 4 + 0.5 n)
# 8 s: 4 s after agent 2's kill. Its D grows from 0.5 s of silence at up to a = g tan(10 deg) =
# 1.73 m/s^2 (agent/control.py), so by 0.5 + (2 * 1 m / a)^0.5 = 1.6 s it is at its 1 m cap and
# vehicle 1 backs off (3 cm past D needs ~0.7 s of silence plus ~0.3 s of flight): the rest is
# 2.4 s of flying clear at the full margin, the failsafe (1 s) and 4 status lines (1 Hz) within.
KILL_AGENT_AT_S, KILL_VEHICLES_AT_S = 4.0, 8.0
COM_OF_LOSS_T_S, STEP_S = 1.0, 0.02
WALL_SLACK_S = 0.15  # kill -> STATUSTEXT on the wall clock: scheduling + UDP on a busy machine
SEP_TOL_M = 0.03
FAULTS_EXTRA_TOL_M = 0.03  # late neighbour states under issue 5's faults (see the assertion)
HEARTBEAT_TIMEOUT_S, EXIT_MARGIN_S = 3.0, 3.0  # agent: MavlinkLinkConfig.heartbeat_timeout_s


@dataclass
class FailureRun:
    faults: bool
    out: Path
    kill_agent_wall_s: float
    kill_agent_mission_s: float
    failsafe: Any  # Heard (STATUSTEXT)
    mode_before: tuple[int, int]
    mode_after: tuple[int, int] | None
    last_known_v2: Any  # NeighbourState heard on Zenoh before the kill
    v2_actual_enu: np.ndarray  # (K, 4): mission t, ENU position of vehicle 2 after the kill
    alive_at_vehicle_kill: dict[int, bool]
    status_t_before_vehicle_kill: dict[int, float]
    stale_before_vehicle_kill: dict[int, list[int]]
    exit_after_s: dict[int, float] = field(default_factory=dict)
    exit_code: dict[int, int | None] = field(default_factory=dict)


def _mission_t(gcs: Any, sysid: int) -> float:
    t = gcs.vehicle_time_s(sysid)
    return -1e9 if t is None else t - LEAD_S


# issue 5's fault set (test_faults_sil.py): Zenoh receive path, and MAVLink through a relay
ZENOH_FAULTS = ("--zenoh-loss", "0.2", "--zenoh-jitter-ms", "50")
MAVLINK_LOSS = "0.1"
RELAY_OFFSET = 50  # relay ports: the port block's base + 50 + i


@pytest.fixture(scope="module", params=[False, True], ids=["clean", "faults"])
def failure_run(
    request: pytest.FixtureRequest, tmp_path_factory: pytest.TempPathFactory, sil: SimpleNamespace
) -> FailureRun:
    faults: bool = request.param
    tmp = tmp_path_factory.mktemp("failures_faults" if faults else "failures")
    src = sil.hover_toml(
        tmp / "hover_line3.toml",
        spacing_m=SPACING_M,
        d_m=D_M,
        pull_m=PULL_M,
        duration_s=60.0,
    )
    sc = load_scenario(src)
    ports = sil.port_block(6 if faults else 2)
    swarm = "it-failures-faults" if faults else "it-failures"
    out = tmp / "run"
    spec = sil.write_spec(sc, tmp / "vehicles.json", LEAD_S)
    procs = sil.Procs()
    gcs = sil.GcsListener(ports.gcs_port)
    tap = None
    try:
        extra: tuple[str, ...] = ("--tlog", str(out / "tlog"))
        if faults:  # the vehicles send to the relays, which forward to the agents' ports
            relay_base = ports.base + RELAY_OFFSET
            extra += ("--api-port-base", str(relay_base))
            for i in range(len(sc.vehicles)):
                relay = procs.start(
                    f"relay_{i + 1}",
                    [sil.PY, "-m", "mavformation.launch.udp_relay",
                     "--listen", f"127.0.0.1:{relay_base + i}",
                     "--forward", f"127.0.0.1:{ports.api_port_base + i}",
                     "--loss", MAVLINK_LOSS, "--seed", str(11 + i), "--duration", "120"],
                    out / f"relay_{i + 1}.log",
                    tier=1,
                )  # fmt: skip
                sil.wait_ready(relay)
        vehicles = procs.start(
            "sim-vehicles", sil.vehicles_cmd(spec, ports, extra=extra), out / "sim.log", tier=1
        )
        sil.wait_ready(vehicles)
        eps = tuple(ports.zenoh_endpoint(i) for i in range(3))
        agents = {}
        for i, v in enumerate(sc.vehicles):
            cmd = sil.agent_cmd(
                src,
                v.vehicle_id,
                ports.api_port_base + i,
                swarm,
                out,
                LEAD_S,
                listen=(eps[i],),
                connect=tuple(e for e in eps if e != eps[i]),
            )
            if faults:
                cmd += [*ZENOH_FAULTS, "--fault-seed", str(21 + i)]
            agents[v.vehicle_id] = procs.start(
                f"agent_{v.vehicle_id}", cmd, out / f"agent_{v.vehicle_id}.log"
            )
        tap = sil.ZenohTap(swarm, list(eps))

        # 1. kill agent 2 in flight (in OFFBOARD, converged).
        sil.wait_until(lambda: _mission_t(gcs, 2) >= KILL_AGENT_AT_S, 40, "mission t = 4 s")
        hb = gcs.messages(2, "HEARTBEAT")
        mode_before = sil.px4_main_mode(hb[-1].msg.custom_mode)
        kill_mission_s = _mission_t(gcs, 2)
        kill_wall = time.monotonic()
        os.kill(agents[2].pid, signal.SIGKILL)
        failsafe = sil.wait_until(
            lambda: next(
                (
                    h
                    for h in gcs.messages(2, "STATUSTEXT", kill_wall)
                    if h.msg.text.startswith("Failsafe")
                ),
                None,
            ),
            5.0,
            "vehicle 2's failsafe STATUSTEXT",
            poll_s=0.01,
        )
        after = sil.wait_until(
            lambda: gcs.messages(2, "HEARTBEAT", failsafe.t_s), 3.0, "a heartbeat after it"
        )
        mode_after = sil.px4_main_mode(after[0].msg.custom_mode)
        last_v2 = tap.state(2)  # what the others last heard (anything in flight has landed)

        # 2. the others fly on clear of vehicle 2; 3. kill the vehicles.
        at = f"mission t = {KILL_VEHICLES_AT_S} s"
        sil.wait_until(lambda: _mission_t(gcs, 1) >= KILL_VEHICLES_AT_S, 30, at)
        alive = {vid: agents[vid].alive() for vid in (1, 3)}
        status_t, stale = {}, {}
        for vid in (1, 3):
            st = sil.read_agent_log(agents[vid].log).status
            status_t[vid] = st[-1]["t_s"] if st else -1.0
            stale[vid] = st[-1]["stale"] if st else []
        lpos = gcs.messages(2, "LOCAL_POSITION_NED", kill_wall)
        start = np.array(sc.vehicles[1].start_enu_m)
        v2_actual = np.array(
            [
                # own origin: the ground point below the start (docs/mavlink.md)
                [
                    h.msg.time_boot_ms / 1000 - LEAD_S,
                    start[0] + h.msg.y,
                    start[1] + h.msg.x,
                    -h.msg.z,
                ]
                for h in lpos
            ]
        )
        kill_vehicles = time.monotonic()
        os.kill(vehicles.pid, signal.SIGKILL)
        run = FailureRun(
            faults,
            out,
            kill_wall,
            kill_mission_s,
            failsafe,
            mode_before,
            mode_after,
            last_v2,
            v2_actual,
            alive,
            status_t,
            stale,
        )
        pending = {1, 3}
        deadline = kill_vehicles + HEARTBEAT_TIMEOUT_S + EXIT_MARGIN_S + 5.0
        while pending and time.monotonic() < deadline:
            for vid in sorted(pending):
                rc = agents[vid].popen.poll()
                if rc is not None:
                    run.exit_code[vid] = rc
                    run.exit_after_s[vid] = time.monotonic() - kill_vehicles
                    pending.discard(vid)
            time.sleep(0.01)
        return run
    finally:
        if tap is not None:
            tap.close()
        gcs.close()
        procs.stop_all()


def test_killed_agents_vehicle_fails_safe_in_time(
    failure_run: FailureRun, sil: SimpleNamespace
) -> None:
    r = failure_run
    delay_s = r.failsafe.t_s - r.kill_agent_wall_s
    lost = re.search(r"lost ([0-9.]+) s", r.failsafe.msg.text)
    print(
        f"agent 2 killed at mission t = {r.kill_agent_mission_s:.2f} s; vehicle 2: "
        f"{r.failsafe.msg.text!r} {delay_s * 1e3:.0f} ms (wall) after the kill;"
        f" mode {r.mode_before} -> {r.mode_after}"
    )
    assert r.mode_before == (sil.PX4_OFFBOARD, 0)  # it was flying OFFBOARD for its agent
    assert lost is not None
    # On the vehicle's clock: the first step past the timeout (docs/mavlink.md) ...
    assert COM_OF_LOSS_T_S <= float(lost.group(1)) <= COM_OF_LOSS_T_S + STEP_S + 1e-3
    # ... and on the wall clock, from the kill (the last setpoint was sent just before it).
    assert delay_s <= COM_OF_LOSS_T_S + STEP_S + WALL_SLACK_S
    # (it can be a little shorter than COM_OF_LOSS_T: the last setpoint may precede the kill
    # when the agent was late on its last states)
    assert r.mode_after == (sil.PX4_AUTO, sil.PX4_LOITER)  # COM_OBL_ACT = 0: hold position


def test_other_agents_keep_flying_clear_of_the_dead_vehicle(
    failure_run: FailureRun, sil: SimpleNamespace
) -> None:
    r = failure_run
    assert r.last_known_v2 is not None
    last_y = float(r.last_known_v2.pos_enu_m[1])
    print(
        f"vehicle 2 last heard on Zenoh at t = {r.last_known_v2.t_s:.2f} s, y = {last_y:.4f} m;"
        f" agents 1, 3 alive at t = {KILL_VEHICLES_AT_S} s: {r.alive_at_vehicle_kill},"
        f" last status lines at t = {r.status_t_before_vehicle_kill},"
        f" stale {r.stale_before_vehicle_kill}"
    )
    # kill_agent_mission_s is from the 10 Hz GCS stream: up to 0.1 s behind the vehicle
    assert r.last_known_v2.t_s <= r.kill_agent_mission_s + 0.1 + STEP_S
    assert all(r.alive_at_vehicle_kill.values())
    for vid in (1, 3):
        assert r.status_t_before_vehicle_kill[vid] >= KILL_VEHICLES_AT_S - 2.0  # 1 Hz lines
        # vehicle 2 is reported stale, and still avoided (docs/zenoh.md): not forgotten
        assert r.stale_before_vehicle_kill[vid] == [2]
        tr = sil.read_tracks(r.out / f"agent_{vid}.csv")[vid]
        after = tr[tr[:, 0] > r.kill_agent_mission_s]
        assert after[-1, 0] >= KILL_VEHICLES_AT_S - 1.0
        sep = np.abs(after[:, 2] - last_y)
        ref_sep = np.abs(after[:, 5] - last_y)  # where the formation would put it
        # vs the real vehicle 2 (it holds where its failsafe caught it), from the GCS stream
        real = np.abs(
            after[:, 2] - np.interp(after[:, 0], r.v2_actual_enu[:, 0], r.v2_actual_enu[:, 2])
        )
        print(
            f"vehicle {vid} after the kill: min |y - y2 last known| {sep.min():.4f} m (D = {D_M}"
            f" m, tolerance {SEP_TOL_M} m; its reference {ref_sep.max():.4f} m from it), median"
            f" {np.median(sep):.4f} m, max {sep.max():.4f} m; vs vehicle 2's real position: min"
            f" {real.min():.4f} m"
        )
        # Under faults the neighbour states are up to ~150 ms old (test_faults_sil.py's budget),
        # ~3 cm more at the speeds here; measured 0.964 m once (CI), 0.991-0.997 m otherwise.
        assert sep.min() >= D_M - SEP_TOL_M - (FAULTS_EXTRA_TOL_M if r.faults else 0.0)
        if vid == 1:  # the rule is what keeps it there: its reference is inside the band by
            # more than the tolerance, so tracking alone could not pass the check above (under
            # faults vehicle 2 was once killed 6 cm off its slot: reference 0.963 m from it)
            assert ref_sep.max() < D_M - SEP_TOL_M
            # and a silent neighbour's D grows with its silence (agent.py, stale_margin_max_m
            # = 1 m): vehicle 1 backs off beyond D, never more than D + the cap
            assert D_M + 0.03 < sep.max() <= D_M + 1.0 + SEP_TOL_M
    drift = np.abs(r.v2_actual_enu[:, 2] - last_y).max()
    print(f"vehicle 2 after the kill: at most {drift * 100:.1f} cm from its last known y")


def test_killed_vehicles_agents_say_so_and_exit_3(
    failure_run: FailureRun, sil: SimpleNamespace
) -> None:
    r = failure_run
    after = {vid: round(s, 2) for vid, s in r.exit_after_s.items()}
    print(f"agents' exit status after kill -9 sim-vehicles: {r.exit_code}, after {after} s")
    for vid in (1, 3):
        assert r.exit_code.get(vid) == sil.EXIT_VEHICLE
        assert r.exit_after_s[vid] <= HEARTBEAT_TIMEOUT_S + EXIT_MARGIN_S
        # not before the timeout: the last heartbeat (1 Hz) came at most 1 s before the kill
        # (under 10 % loss, the last one heard may be older: 2 lost in a row, 1 % of kills)
        lost_hb_s = 2.0 if r.faults else 0.0
        assert r.exit_after_s[vid] >= HEARTBEAT_TIMEOUT_S - 1.0 - 0.1 - lost_hb_s
        log = sil.read_agent_log(r.out / f"agent_{vid}.log")
        assert any("vehicle lost" in line for line in log.text), log.text[-5:]
        assert log.bus is not None  # it closed its bus cleanly and reported its counters


@pytest.mark.parametrize("faults", [False, True], ids=["clean", "faults"])
def test_launcher_reports_the_vehicles_lost(
    faults: bool, tmp_path: Path, sil: SimpleNamespace, capsys: pytest.CaptureFixture[str]
) -> None:
    src = sil.hover_toml(
        tmp_path / "hover_line3.toml",
        spacing_m=SPACING_M,
        d_m=D_M,
        duration_s=60.0,
    )
    ports = sil.port_block(7 if faults else 3)
    out = tmp_path / "run"
    fault_opts: dict[str, Any] = {}
    if faults:
        fault_opts = {
            "mavlink_faults": FaultSpec(loss=float(MAVLINK_LOSS)),
            "zenoh_faults": FaultSpec(loss=0.2, jitter_ms=50.0),
            "relay_port_base": ports.base + RELAY_OFFSET,
        }
    killed: dict[str, float] = {}
    stop = threading.Event()

    def kill_sim_vehicles() -> None:
        """Once agent 1 reports a mission step (t >= 0), kill -9 the launcher's sim-vehicles
        child: during the mission, which is all the launcher's report is about."""
        while not stop.wait(0.05):
            log = out / "agent_1.log"
            st = sil.read_agent_log(log).status if log.exists() else []
            if st and st[-1]["t_s"] >= 0.0:
                for pid in children(os.getpid()):
                    if "sim_vehicles.cli" in cmdline(pid) and str(ports.gcs_port) in cmdline(pid):
                        os.kill(pid, signal.SIGKILL)
                        killed["t"] = time.monotonic()
                        return

    killer = threading.Thread(target=kill_sim_vehicles, daemon=True)
    killer.start()
    try:
        opts = ports.swarm_options(out, "it-launcher", progress=False, **fault_opts)
        rc = run_swarm(load_scenario(src), opts)
    finally:
        stop.set()
        killer.join(timeout=5)
    took = time.monotonic() - killed["t"] if "t" in killed else float("nan")
    err = capsys.readouterr()
    print(err.out + err.err)
    print(f"run_swarm returned {rc}, {took:.1f} s after sim-vehicles was killed")
    assert "t" in killed
    assert rc != 0
    assert "sim-vehicles exited during the mission" in err.err
    assert (out / "telemetry.csv").is_file()  # the run directory is still collected
