"""The vehicle profile reaches the SIL swarm: paper_fig8 (cut to 6 s) on the ``px4`` profile
through ``mavformation swarm --lockstep`` equals the offline run with the same profile.

Both sides must honour the profile for this to hold: the launcher writes it into the
sim-vehicles spec, the vehicles fly PX4's inner loop on the SIH airframe and advertise
MPC_THR_HOVER = 0.5, from which the agents learn their thrust scale, as the offline link does.
With the exact solver the runs agree to the telemetry's 1e-6 m (test_swarm_lockstep.py)."""

from __future__ import annotations

from pathlib import Path
from types import SimpleNamespace

import pytest

from mavformation.scenario.load import load_scenario

pytestmark = [pytest.mark.integration, pytest.mark.timeout(240)]

PX4 = ("vehicle_defaults.profile=px4",)


def test_lockstep_swarm_on_the_px4_profile_is_the_offline_run(
    tmp_path: Path, sil: SimpleNamespace
) -> None:
    from mavformation.scenario.offline import run_scenario

    fig8 = sil.scenario_variant(sil.SCENARIOS / "paper_fig8.toml", tmp_path / "fig8.toml",
                                duration_s=6.0, settle_time_s=3.0)  # fmt: skip
    sets = (*sil.EXACT, *PX4)
    offline = tmp_path / "offline"
    sc = load_scenario(fig8, sets)
    assert {v.profile for v in sc.vehicles} == {"px4"}
    run_scenario(sc, offline, record_timing=False, plots=False)
    out = tmp_path / "sil"
    cmd, how = sil.swarm_cli_cmd(fig8, out, sil.port_block(0), "it-profile", lockstep=True,
                                 sets=sets)  # fmt: skip
    rc, wall_s = sil.run_bounded(cmd, tmp_path / "swarm.log", timeout_s=180)
    assert rc == 0, (tmp_path / "swarm.log").read_text()
    diff_m, only = sil.compare_runs(offline / "telemetry.csv", out / "telemetry.csv")
    assert not only, f"rows in one run only: {sorted(only)[:10]}"
    print(f"ran: {how}; px4 lockstep vs offline, DAQP: max |difference| = {diff_m * 1e3:.4f} mm")
    assert diff_m <= sil.EXACT_EQUAL_M
    assert '"profile": "px4"' in (out / "vehicles.json").read_text()
