"""tools/scenarios/legs_abreast_column_triangle_reversed.toml flown offline: line abreast ->
column -> triangle -> reversed line abreast, each change when every vehicle has settled.

Targets (issue 15, "formation changes where vehicles cross"): every leg reached within 0.3 m,
the half-space rule held within 5 cm, and no deadlock (a deadlock would leave a "when settled"
leg waiting for ever: the last leg would not begin, or not be reached, by the end)."""

from __future__ import annotations

from pathlib import Path

import pytest

from mavformation.scenario.legs_report import leg_metrics, read_leg_history
from mavformation.scenario.load import load_scenario
from mavformation.scenario.offline import run_scenario
from mavformation.scenario.report import read_tracks
from mavformation.sweep.metrics import flight_metrics

SCENARIO = Path(__file__).parents[2] / "tools/scenarios/legs_abreast_column_triangle_reversed.toml"


@pytest.fixture(scope="module")
def flown(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("legs")
    run_scenario(load_scenario(SCENARIO), out, record_timing=False, plots=False)
    return out


def test_every_leg_is_reached_and_agreed(flown: Path) -> None:
    sc = load_scenario(SCENARIO)
    tracks = read_tracks(flown / "telemetry.csv")
    history = read_leg_history(flown)
    m = leg_metrics(sc, tracks, history, tol_m=0.3)
    print(m, history[1])
    assert m["legs_agreed"]  # the shared medium: every agent changed at the same step
    assert [k for k, _ in history[1]] == [0, 1, 2, 3]
    assert m["legs_reached"] == m["legs_total"] == 4
    # each change waited for the one before: after its ramp, plus the 1 s hold
    starts = [t for _, t in history[1]]
    for k in range(1, 4):
        assert starts[k] >= starts[k - 1] + sc.legs[k - 1].ramp_s + sc.legs[k].settle_hold_s


def test_the_rule_holds_while_vehicles_cross(flown: Path) -> None:
    sc = load_scenario(SCENARIO)
    m = flight_metrics(sc, read_tracks(flown / "telemetry.csv"), 8.0, 0.3)
    print(m)
    assert m["rule_margin_m"] >= -0.05
    assert m["min_distance_m"] >= 2 * sc.protection_radius_m
    assert m["qp_failures"] == 0
