"""Opt-in: real autopilots (PX4 SITL with SIH, ArduCopter SITL), built as in /work/shared/SITL.md.

Run when ``MAVFORMATION_PX4_BIN`` / ``MAVFORMATION_ARDUCOPTER_BIN`` name the binaries; skipped with
that reason otherwise (CI has neither). Each test creates its own network and PID namespace
(``unshare -n -p -f --kill-child``): both autopilots bind 0.0.0.0, and when the test ends, on
failure or timeout too, killing the namespace's first process ends every process in it.

    MAVFORMATION_PX4_BIN=/work/sitl/px4/build/px4_sitl_default/bin/px4 \\
    MAVFORMATION_ARDUCOPTER_BIN=/work/sitl/ardupilot/build/sitl/bin/arducopter \\
        .venv/bin/python -m pytest -q tests/real_autopilots -s
"""

from __future__ import annotations

import json
import os
import shlex
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

REPO = Path(__file__).resolve().parents[2]
SCRIPT = REPO / "tools" / "real_autopilots.py"
sys.path.insert(0, str(REPO))

from tools.real_autopilots_measure import analyse  # noqa: E402
from tools.real_autopilots_procs import ARDUCOPTER_ENV, PX4_ENV, binary  # noqa: E402

pytestmark = [pytest.mark.integration, pytest.mark.timeout(900)]

SIH_T_TAU_S = 0.05  # PX4 SIH motor time constant (SIH_T_TAU default)
SIH_DRAG_1_S = 1.0  # SIH_KDV / SIH_MASS = 1 N/(m/s) / 1 kg


def _need(env: str) -> Path:
    b = binary(env)
    if b is None:
        pytest.skip(f"{env} is not set to an executable autopilot binary")
    if shutil.which("unshare") is None:
        pytest.skip("unshare not found: cannot make the test's network namespace")
    return b


def _in_namespace(args: list[str], env: dict[str, str], log: Path, timeout_s: float) -> int:
    """Run the script inside a fresh network + PID namespace; all its processes die with it."""
    inner = "ip link set lo up && exec " + " ".join(shlex.quote(a) for a in args)
    cmd = ["unshare", "-n", "-p", "-f", "--kill-child", "bash", "-c", inner]
    with log.open("w") as fh:
        proc = subprocess.Popen(cmd, cwd=REPO, stdout=fh, stderr=subprocess.STDOUT,
                                env=dict(os.environ, **env))  # fmt: skip
        try:
            return proc.wait(timeout=timeout_s)
        finally:
            if proc.poll() is None:
                proc.kill()  # --kill-child: the namespace's init dies, and with it everything
                proc.wait()


def _measure(kind: str, env: str, tmp: Path) -> dict:
    b = _need(env)
    out = tmp / "m.json"
    rc = _in_namespace([sys.executable, str(SCRIPT), "measure", "--autopilot", kind, "--tilt-deg",
                        "5", "--repeats", "3", "--out", str(out)], {env: str(b)},
                       tmp / "log.txt", 600)  # fmt: skip
    print((tmp / "log.txt").read_text()[-3000:])
    assert rc == 0, (tmp / "log.txt").read_text()[-3000:]
    raw = json.loads(out.read_text())
    assert "record" in raw, raw.get("identify")  # the steps ran to the end (no abort)
    return raw


def test_px4_sih_inner_loop(tmp_path: Path) -> None:
    """SIH's and PX4's own parameters are the truth.
    - Thrust: the lag fitted on SIH's true vertical velocity contains SIH_T_TAU (motor lag)
      within its 95 % interval plus one grid step (the truth is timed by arrival, which moves
      the delay, not the lag's shape); the drag is SIH_KDV / SIH_MASS within 10 % (the fit's
      drag column is exact for SIH's linear drag; 10 % covers the EKF-driven thrust bias).
    - Roll/pitch, on PX4's own time-stamped attitude estimate: a P attitude loop around a rate
      loop of unit DC gain has the mean delay 1 / MC_ROLL_P = 0.25 s; the reference model adds
      2 / MC_REF_W_N = 0.04 s, the answer reaches PX4 up to one step (0.02 s) late, and on a
      known S-shaped response (the profiles' px4 model, first moment 0.28 s) the first-order +
      delay fit sat 0.04 s below the first moment: tau + d in [0.25 - 0.05, 0.25 + 0.06]."""
    fits = analyse(_measure("px4", PX4_ENV, tmp_path))
    print(json.dumps(fits, indent=1))
    z = fits["z"]["true_velocity"]
    assert "error" not in z, z
    lo, hi = z["tau_ci_s"]
    assert lo - 0.005 <= SIH_T_TAU_S <= hi + 0.005, z
    assert z["drag_1_s"] == pytest.approx(SIH_DRAG_1_S, rel=0.1), z
    att = [fits[a]["attitude_estimate"] for a in "xy"]
    assert all("error" not in f for f in att), att
    for f in att:
        assert 0.20 <= f["lag_sum_s"] <= 0.31, f


def test_arducopter_inner_loop(tmp_path: Path) -> None:
    """ArduCopter shapes attitude commands with ATC_INPUT_TC = 0.15 s (copter defaults): the
    attitude's tau + d must contain it within its 95 % interval plus one control step (the
    answer reaches the vehicle up to 20 ms after the state it answers)."""
    fits = analyse(_measure("arducopter", ARDUCOPTER_ENV, tmp_path))
    print(json.dumps(fits, indent=1))
    att = [fits[a]["attitude"] for a in "xy" if "error" not in fits[a]["attitude"]]
    assert att, fits
    for f in att:
        lo, hi = f["lag_sum_ci_s"]
        assert lo - 0.02 <= 0.15 <= hi + 0.02, f


@pytest.mark.parametrize(("kind", "env"), [("px4", PX4_ENV), ("arducopter", ARDUCOPTER_ENV)])
def test_fig8_slot_flight(kind: str, env: str, tmp_path: Path) -> None:
    """The agent flies paper_fig8's slot on the real autopilot to the end and hands it back: a
    row of docs/real_autopilots.md, with every metric finite."""
    b = _need(env)
    skip = "--skip-arducopter" if kind == "px4" else "--skip-px4"
    rc = _in_namespace([sys.executable, str(SCRIPT), "table", "--only", "fig8", "--lag-aware", skip,
                        "--runs", str(tmp_path / "runs"), "--out", str(tmp_path / "t.md")],
                       {env: str(b)}, tmp_path / "log.txt", 800)  # fmt: skip
    print((tmp_path / "log.txt").read_text()[-3000:])
    assert rc == 0
    res = json.loads((tmp_path / "runs" / "results.json").read_text())["results"]["fig8"]
    row = res["PX4 SIH" if kind == "px4" else "ArduCopter SITL"]
    assert "error" not in row, row
    assert all(np.isfinite(row[k]) for k in ("tilt_mean_deg", "sway_pp_m", "max_error_m"))
    exits = json.loads(next((tmp_path / "runs").glob("fig8_*/agents_exit.json")).read_text())
    assert set(exits.values()) == {0}, exits
