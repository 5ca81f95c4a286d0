"""Opt-in (``MAVFORMATION_PX4_BIN``, ``MAVFORMATION_ARDUCOPTER_BIN``): paper_fig10 on three real
autopilots in one command, no other flag (issue 14):

    mavformation swarm tools/scenarios/paper_fig10.toml --vehicles px4-sih --px4-bin PATH

One autopilot per vehicle, homed at its start, booted on the ground; the agents take off, agree
t = 0 over Zenoh, fly, and hand back; vehicle 2's push is the simulator's wind, set on the
agreed clock. Run inside a network + PID namespace the test creates (killing its first process
ends every process in it).

    MAVFORMATION_PX4_BIN=/work/sitl/px4/build/px4_sitl_default/bin/px4 \\
    MAVFORMATION_ARDUCOPTER_BIN=/work/sitl/ardupilot/build/sitl/bin/arducopter \\
        .venv/bin/python -m pytest -q tests/real_autopilots/test_swarm_autopilots.py -s
"""

from __future__ import annotations

import csv
import json
import os
import shlex
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from mavformation.launch.autopilots import ARDUCOPTER_ENV, PX4_ENV, binary
from mavformation.scenario.load import load_scenario

REPO = Path(__file__).resolve().parents[2]
FIG10 = REPO / "tools" / "scenarios" / "paper_fig10.toml"
KINDS = {"px4-sih": (PX4_ENV, "--px4-bin"), "ardupilot-sitl": (ARDUCOPTER_ENV, "--arducopter-bin")}
PARAMS = {
    "px4-sih": {"SIH_WIND_N", "SIH_WIND_E"},
    "ardupilot-sitl": {"SIM_WIND_SPD", "SIM_WIND_DIR"},
}
# A PARAM_SET reaches the simulator over loopback in well under a control step; under the load
# of a shared 2-core machine the launcher's thread may wake a few steps late: 5 steps.
WIND_LATE_S = 0.1

pytestmark = [pytest.mark.integration, pytest.mark.timeout(600)]


@pytest.mark.parametrize("kind", sorted(KINDS), ids=["arducopter", "px4"])  # as the other tests
def test_fig10_swarm_in_one_command(kind: str, tmp_path: Path) -> None:
    env, flag = KINDS[kind]
    b = binary(env)
    if b is None:
        pytest.skip(f"{env} is not set to an executable autopilot binary")
    if shutil.which("unshare") is None:
        pytest.skip("unshare not found: cannot make the test's network namespace")
    out = tmp_path / "run"
    cmd = [sys.executable, "-m", "mavformation.cli", "swarm", str(FIG10), "--vehicles", kind,
           flag, str(b), "--out", str(out)]  # fmt: skip
    inner = "ip link set lo up && exec " + shlex.join(cmd)
    log = tmp_path / "log.txt"
    clean_env = {k: v for k, v in os.environ.items() if k not in (PX4_ENV, ARDUCOPTER_ENV)}
    with log.open("w") as fh:
        p = subprocess.Popen(["unshare", "-n", "-p", "-f", "--kill-child", "bash", "-c", inner],
                             cwd=REPO, stdout=fh, stderr=subprocess.STDOUT,
                             env=clean_env)  # fmt: skip
        try:
            rc = p.wait(timeout=540)
        finally:
            if p.poll() is None:
                p.kill()
                p.wait()
    text = log.read_text()
    print(text[-3000:])
    assert rc == 0, text[-3000:]
    sc = load_scenario(FIG10)
    # Every vehicle flown from t = 0 to the end, each from its own autopilot's directory.
    with (out / "telemetry.csv").open() as fh:
        rows = list(csv.DictReader(fh))
    for v in sc.vehicles:
        t = [float(r["t_s"]) for r in rows if int(r["vehicle"]) == v.vehicle_id]
        # (steps a loaded machine misses are missing rows: only "before the push, to the end")
        push_s = sc.disturbances[0].start_s
        assert t and min(t) < push_s and max(t) > sc.duration_s - 1.0, (v.vehicle_id, t[:3], t[-3:])
        name = ("px4_" if kind == "px4-sih" else "arducopter_") + str(v.vehicle_id)
        assert (out / name).is_dir() and (out / f"{name}.log").stat().st_size > 0
    # One t = 0 for all (agreed over Zenoh), and the push set on it as the simulator's wind.
    clocks = [json.loads(ln)["clock"] for a in sc.vehicles
              for ln in (out / f"agent_{a.vehicle_id}.log").read_text().splitlines()
              if ln.startswith('{"vehicle"') and '"clock"' in ln]  # fmt: skip
    assert len(clocks) == 3 and len({c["t0_unix_s"] for c in clocks}) == 1, clocks
    winds = json.loads((out / "winds.json").read_text())
    assert winds["errors"] == []
    on = [e for e in winds["events"] if e["t_s"] == 8.0 and e["vehicle"] == 2]
    off = [e for e in winds["events"] if e["t_s"] == 14.0 and e["vehicle"] == 2]
    assert {e["param"] for e in on} == PARAMS[kind] == {e["param"] for e in off}
    for e in on + off:
        assert e["confirmed_late_s"] is not None and e["confirmed_late_s"] < WIND_LATE_S, e
    assert max(abs(e["value"]) for e in on) > 1.0 and all(
        e["value"] == 0.0 for e in off if e["param"] != "SIM_WIND_DIR"
    )
