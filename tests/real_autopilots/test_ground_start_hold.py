"""Opt-in (``MAVFORMATION_ARDUCOPTER_BIN``, ``MAVFORMATION_PX4_BIN``): the agent takes a real
autopilot off the ground by itself and hands it back in a hold that needs no pilot (issue 14).

One SITL quad at the scenario's [world] (its home), one agent with no clock flag and no takeoff
help: ArduCopter GUIDED, arm, NAV_TAKEOFF 3 m above home (PX4: AUTO.TAKEOFF to home's AMSL +
3 m), the agreed t = 0 (a group of one), offboard (GUIDED_NOGPS / OFFBOARD), 6 s of hover at its
start, then the hand-back: ArduCopter BRAKE, PX4 AUTO.LOITER. A ground station then watches the
vehicle for HOLD_WATCH_S: it must stay in that mode at its height (ArduCopter's LOITER with
SITL's throttle at minimum descends to the ground). Each run in its own network + PID namespace.

    MAVFORMATION_ARDUCOPTER_BIN=/work/sitl/ardupilot/build/sitl/bin/arducopter \\
    MAVFORMATION_PX4_BIN=/work/sitl/px4/build/px4_sitl_default/bin/px4 \\
        .venv/bin/python -m pytest -q tests/real_autopilots/test_ground_start_hold.py -s
"""

from __future__ import annotations

import json
import os
import shlex
import shutil
import subprocess
import sys
import time
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(REPO))

pytestmark = [pytest.mark.integration, pytest.mark.timeout(600)]

HOLD_WATCH_S = 8.0
# kind: (binary's variable, --autopilot, the hold's HEARTBEAT.custom_mode, GCS port)
KINDS = {
    "arducopter": ("MAVFORMATION_ARDUCOPTER_BIN", "ardupilot", 17, None),  # BRAKE
    "px4": ("MAVFORMATION_PX4_BIN", "px4", (4 << 16) | (3 << 24), 14550),  # AUTO.LOITER
}
START_Z_M = 3.0
SCENARIO = f"""
name = "arducopter_ground_start"
duration_s = 6.0
settle_time_s = 0.0
start = "ground"
[world]
lat_deg = -35.363261
lon_deg = 149.165230
alt_m = 584.0
[formation.trajectory]
origin_enu_m = [0.0, 0.0, {START_Z_M}]
speed_m_s = 0.0
[[formation.slots]]
vehicle_id = 1
offset_m = [0.0, 0.0, 0.0]
[[vehicles]]
vehicle_id = 1
start_enu_m = [0.0, 0.0, {START_Z_M}]
"""


def run_inside(kind: str, out: Path) -> int:
    """In the namespace: SITL, the agent, then the ground station's watch (results.json)."""
    from pymavlink import mavutil

    from mavformation.scenario.load import load_scenario
    from tools.real_autopilots_procs import TRUTH_PORT_BASE, Autopilots, binary

    env, autopilot, _, gcs_port = KINDS[kind]
    bin_path = binary(env)
    assert bin_path is not None
    scenario = out / "scenario.toml"
    scenario.write_text(SCENARIO)
    sc = load_scenario(scenario, [])
    home = sc.world
    aps = Autopilots(out)
    res: dict[str, object] = {}
    try:
        if kind == "px4":
            aps.px4(bin_path, 0, home)  # type: ignore[arg-type]
        else:
            aps.arducopter(bin_path, 0, 1, home)  # type: ignore[arg-type]
        port = gcs_port if gcs_port is not None else TRUTH_PORT_BASE
        gcs = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}")
        cmd = [sys.executable, "-m", "mavformation.cli", "agent", str(scenario),
               "--vehicle-id", "1", "--api-port", "14540", "--autopilot", autopilot,
               "--out", str(out / "agents"), "--log-level", "INFO"]  # fmt: skip
        agent = aps.start("agent_1", cmd, out)
        t0 = time.monotonic()
        rc = agent.popen.wait(timeout=400)
        res["agent_rc"], res["agent_s"] = rc, round(time.monotonic() - t0, 1)
        while gcs.recv_match(blocking=False) is not None:  # what queued during the flight
            pass
        # SITL's second serial port streams nothing by default: ask for the position at 10 Hz
        gcs.mav.command_long_send(1, 1, mavutil.mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 0,
                                  mavutil.mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, 1e5,
                                  0, 0, 0, 0, 0)  # fmt: skip
        alts, modes = [], []
        t_end = time.monotonic() + HOLD_WATCH_S
        while time.monotonic() < t_end:
            m = gcs.recv_match(type=["GLOBAL_POSITION_INT", "HEARTBEAT"], blocking=True, timeout=1)
            if m is None:
                continue
            if m.get_type() == "HEARTBEAT" and m.get_srcSystem() == 1 and m.type == 2:
                modes.append(int(m.custom_mode))
            elif m.get_type() == "GLOBAL_POSITION_INT":
                alts.append(m.relative_alt / 1000.0)
        res["modes"], res["alts"] = sorted(set(modes)), alts
    finally:
        aps.stop_all()
    (out / "results.json").write_text(json.dumps(res))
    return 0


@pytest.mark.parametrize("kind", sorted(KINDS))
def test_ground_start_and_a_hold_without_rc(kind: str, tmp_path: Path) -> None:
    from tools.real_autopilots_procs import binary

    env, _, hold_mode, _ = KINDS[kind]
    b = binary(env)
    if b is None:
        pytest.skip(f"{env} is not set to an executable autopilot binary")
    if shutil.which("unshare") is None:
        pytest.skip("unshare not found: cannot make the test's network namespace")
    inner = "ip link set lo up && exec " + shlex.join(
        [sys.executable, "-m", "tests.real_autopilots.test_ground_start_hold", kind, str(tmp_path)]
    )
    log = tmp_path / "log.txt"
    with log.open("w") as fh:
        p = subprocess.Popen(["unshare", "-n", "-p", "-f", "--kill-child", "bash", "-c", inner],
                             cwd=REPO, stdout=fh, stderr=subprocess.STDOUT,
                             env=dict(os.environ, **{env: str(b)}))  # fmt: skip
        try:
            assert p.wait(timeout=550) == 0, log.read_text()[-3000:]
        finally:
            if p.poll() is None:
                p.kill()
                p.wait()
    res = json.loads((tmp_path / "results.json").read_text())
    agent_log = (tmp_path / "agent_1.log").read_text()
    print("\n".join(ln for ln in agent_log.splitlines() if '"t_s"' not in ln)[-4000:])
    status = [
        json.loads(ln) for ln in agent_log.splitlines() if ln.startswith('{"vehicle": 1, "t_s"')
    ]
    print("status", status[:1], status[-1:])
    alts = res["alts"]
    print({k: v for k, v in res.items() if k != "alts"}, "alts", alts[:2], alts[-2:], len(alts))
    assert res["agent_rc"] == 0, agent_log[-3000:]
    done = next(json.loads(ln) for ln in agent_log.splitlines() if '"done"' in ln)
    assert done["steps"] > 0
    heading = [ln for ln in agent_log.splitlines() if "keeping its heading" in ln]
    print(heading)
    assert len(heading) == 1  # flown at the vehicle's own heading: no turn at engage
    assert res["modes"] == [hold_mode]  # handed back in the hold and stays there
    assert len(alts) > 10
    # it holds its height with no pilot: within 0.5 m of the start height, no descent
    assert min(alts) > START_Z_M - 0.5 and max(alts) - min(alts) < 0.5


if __name__ == "__main__":
    raise SystemExit(run_inside(sys.argv[1], Path(sys.argv[2])))
