"""Altitude first (MpcConfig.altitude_band_m): Fig 10's push is 99 % of vehicle 2's lateral
authority, and with the band off the MPC buys lateral force with thrust and climbs over a
metre; with a 0.2 m band the realised climb stays inside it. The band costs separation (the
climb was lateral authority): both are measured and written in docs/mpc.md."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from mavformation.scenario.load import load_scenario
from mavformation.scenario.offline import run_scenario
from mavformation.scenario.report import read_tracks

REPO = Path(__file__).resolve().parents[2]


def _climb(tmp: Path, band: float) -> float:
    sc = load_scenario(
        REPO / "tools/scenarios/paper_fig10.toml",
        ["duration_s=12.0", f"controller.altitude_band_m={band}", "controller.solver=daqp"],
    )
    run_scenario(sc, tmp, plots=False, record_timing=False)
    tracks = read_tracks(tmp / "telemetry.csv")
    return max(float(np.max(t.pos[:, 2] - t.ref[:, 2])) for t in tracks.values())


def test_altitude_band_bounds_the_climb_that_lateral_demand_buys(tmp_path: Path) -> None:
    free = _climb(tmp_path / "off", 0.0)
    held = _climb(tmp_path / "band", 0.2)
    assert free > 0.5, f"the push should make the band-free MPC climb (it climbed {free:.3f} m)"
    # The band is a soft row with an exact penalty: feasible (the vertical channel has all the
    # authority it needs), so it holds; the realised height may exceed the predicted one only by
    # the inner loop's tracking error of a few mm.
    assert held <= 0.2 + 0.01, held
