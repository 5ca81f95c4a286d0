"""Formation legs through the real SIL stack: ``mavformation swarm --lockstep`` of
tools/scenarios/legs_abreast_column_triangle_reversed.toml equals its offline run, and a GCS on
the GCS port hears every vehicle announce every leg.

Real processes: one sim-vehicles (3 vehicles, lockstep), three agents joined by Zenoh peers on
127.0.0.1. The "when settled" changes are agreed through the states' payload v2 (leg index and
settled flag, docs/zenoh.md); in lockstep every agent decides on the same step's statuses as the
offline runner's shared medium, so the exact solver's runs agree to the telemetry's 1e-6 m
(tests/integration/test_swarm_lockstep.py) only if every agent changed leg at the offline step.
The SIL run flies the ``px4`` profile (tests/support/offline_twin.py: PROFILE), so its offline
twin does too; the flight is cut at 22 s: the fourth leg begins at 20.42 s offline on those
vehicles.
"""

from __future__ import annotations

import json
from pathlib import Path
from types import SimpleNamespace

import pytest

from mavformation.scenario.load import load_scenario
from mavformation.scenario.offline import run_scenario

pytestmark = [pytest.mark.integration, pytest.mark.timeout(240)]


def test_lockstep_legs_equal_offline_and_the_gcs_sees_each_leg(
    tmp_path: Path, sil: SimpleNamespace
) -> None:
    src = sil.scenario_variant(
        sil.SCENARIOS / "legs_abreast_column_triangle_reversed.toml",
        tmp_path / "legs.toml",
        duration_s=22.0,
    )
    offline = tmp_path / "offline"
    run_scenario(
        load_scenario(src, list(sil.PROFILE_SETS)), offline, record_timing=False, plots=False
    )
    began = json.loads((offline / "legs.json").read_text())["began_s"]
    names = json.loads((offline / "legs.json").read_text())["legs"]
    assert [k for k, _ in began["1"]] == [0, 1, 2, 3]  # every change happens within 22 s

    ports = sil.port_block(0)
    out = tmp_path / "sil"
    gcs = sil.GcsListener(ports.gcs_port)
    try:
        cmd, how = sil.swarm_cli_cmd(src, out, ports, "it-legs", lockstep=True)
        rc, wall_s = sil.run_bounded(cmd, tmp_path / "swarm.log", timeout_s=180)
    finally:
        gcs.close()
    print(f"ran: {how}; exit {rc} after {wall_s:.1f} s")
    assert rc == 0, (tmp_path / "swarm.log").read_text()
    diff_m, only = sil.compare_runs(offline / "telemetry.csv", out / "telemetry.csv")
    assert not only, f"rows in one run only: {sorted(only)[:10]}"
    print(f"lockstep vs offline with legs: max |position difference| = {diff_m * 1e3:.4f} mm")
    assert diff_m <= sil.EXACT_EQUAL_M

    for vid in (1, 2, 3):
        want = [f"leg {k + 1}/4: {names[k]}" for k, _ in began[str(vid)][1:]]
        heard = [h.msg.text for h in gcs.messages(vid, "STATUSTEXT")]
        legs_heard = [t for t in heard if t.startswith("leg ")]
        assert legs_heard == want, (vid, heard)
        # the agent's own status stream says when (mission time), as offline's legs.json
        log = (out / f"agent_{vid}.log").read_text()
        for k, t in began[str(vid)][1:]:
            assert f"agent {vid}: leg {k + 1}/4: {names[k]} at t = {t:.2f} s" in log, log[-2000:]
