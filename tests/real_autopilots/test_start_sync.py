"""Opt-in (``MAVFORMATION_PX4_BIN``, ``MAVFORMATION_ARDUCOPTER_BIN``): three real autopilots booted
one after the other start the agreed mission within 20 ms of each other, measured on their own
streams (issue 14; tools/start_sync.py, docs/mission_clock.md).

    MAVFORMATION_PX4_BIN=/work/sitl/px4/build/px4_sitl_default/bin/px4 \\
    MAVFORMATION_ARDUCOPTER_BIN=/work/sitl/ardupilot/build/sitl/bin/arducopter \\
        .venv/bin/python -m pytest -q tests/real_autopilots/test_start_sync.py -s
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from mavformation.launch.autopilots import ARDUCOPTER_ENV, PX4_ENV, binary

REPO = Path(__file__).resolve().parents[2]
KINDS = {"px4-sih": PX4_ENV, "ardupilot-sitl": ARDUCOPTER_ENV}
START_SPREAD_S = 0.020  # issue 14's target

pytestmark = [pytest.mark.integration, pytest.mark.timeout(900)]


@pytest.mark.parametrize("kind", sorted(KINDS), ids=["arducopter", "px4"])
def test_real_autopilots_start_within_20_ms(kind: str, tmp_path: Path) -> None:
    b = binary(KINDS[kind])
    if b is None:
        pytest.skip(f"{KINDS[kind]} is not set to an executable autopilot binary")
    cmd = [sys.executable, str(REPO / "tools" / "start_sync.py"), "--vehicles", kind,
           "--bin", str(b), "--out", str(tmp_path)]  # fmt: skip
    env = {k: v for k, v in os.environ.items() if k not in KINDS.values()}
    run = subprocess.run(cmd, capture_output=True, text=True, timeout=850, env=env, cwd=REPO)
    assert run.returncode == 0, run.stdout[-3000:] + run.stderr[-3000:]
    res = json.loads(run.stdout.strip().splitlines()[-1])
    print(res)
    boots = res["boots_after_first_s"]
    assert boots["2"] > 0.0 and boots["3"] > boots["2"]  # booted one after the other
    assert res["spread_ms"] <= START_SPREAD_S * 1e3
    assert all(abs(d) <= START_SPREAD_S * 1e3 for d in res["start_vs_t0_ms"].values())
