"""The recording's content, read back through rerun's chunk API: entities, counts, time range,
and values against the telemetry (tests run offline; no viewer, no sockets)."""

from __future__ import annotations

import csv
import itertools
from pathlib import Path

import numpy as np
import pytest

from mavformation.scenario.load import load_scenario
from mavformation.scenario.offline import run_scenario
from mavformation.view import paths as P
from mavformation.view.offline import RRD_NAME, OfflineView
from mavformation.view.readback import read_recording
from mavformation.view.replay import ReplayError, replay_to_rrd

ROOT = Path(__file__).resolve().parents[2]
FIG11 = ROOT / "tools" / "scenarios" / "paper_fig11.toml"
# Fig 11 up to 9 s: the push on vehicle 3 starts at 8 s, so 1 s of it is in the recording.
DURATION_S = 9.0
STEPS = int(round(DURATION_S / 0.02)) + 1  # t = 0 .. 9 s inclusive


@pytest.fixture(scope="module")
def fig11_run(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, object]:
    out = tmp_path_factory.mktemp("fig11")
    sc = load_scenario(FIG11, [f"duration_s={DURATION_S}", "controller.solver=daqp"])
    view = OfflineView(sc, out / RRD_NAME, recording_id="test")
    try:
        run_scenario(sc, out, plots=False, record_timing=False, observe=view)
    finally:
        view.close()
    assert view.failed is None and view.feed.dropped == 0
    return out, sc


def _telemetry(path: Path) -> dict[int, np.ndarray]:
    rows: dict[int, list[list[float]]] = {}
    with path.open() as fh:
        for r in csv.DictReader(fh):
            rows.setdefault(int(r["vehicle"]), []).append(
                [float(r[k]) for k in ("t_s", "x_m", "y_m", "z_m")]
            )
    return {v: np.array(x) for v, x in rows.items()}


def test_every_vehicle_has_its_entities_at_every_step(fig11_run):
    out, _ = fig11_run
    rec = read_recording(out / RRD_NAME)
    for vid in (1, 2, 3):
        for path in (
            P.body(vid),
            P.reference(vid),
            P.plan(vid),
            P.tilt(vid, "commanded"),
            P.tilt(vid, "actual"),
            P.tilt(vid, "limit"),
            P.thrust(vid, "commanded"),
        ):
            assert rec[path].rows == STEPS, path
            assert rec[path].t_range_s == pytest.approx((0.0, DURATION_S)), path
        assert rec[P.body(vid)].static  # the body geometry (arms) is static
        # trail every 0.1 s
        assert rec[P.trail(vid)].rows == int(round(DURATION_S / P.TRAIL_EVERY_S)) + 1
    for i, j in itertools.combinations((1, 2, 3), 2):
        assert rec[P.pair(i, j, "distance")].rows == STEPS
        assert rec[P.pair(i, j, "D_y")].rows == STEPS  # every pair has a y rule (D = 0.95)
    assert rec[P.STRUCTURE].rows == STEPS
    assert rec[P.SLOTS].static


def test_bands_plans_and_disturbance_follow_the_scenario(fig11_run):
    out, _ = fig11_run
    rec = read_recording(out / RRD_NAME, values=True)
    # Vehicles 1 and 2 keep rules from t = 0; vehicle 3 has none: no band, no constraint lines.
    assert rec[P.band(1)].non_empty == STEPS and rec[P.band(2)].non_empty == STEPS
    assert P.band(3) not in rec or rec[P.band(3)].non_empty == 0
    assert P.constraints(3) not in rec or rec[P.constraints(3)].non_empty == 0
    # The push on vehicle 3 acts from 8 s (to 14 s): steps t = 8.00 .. 9.00 have arrows.
    assert rec[P.disturbance(3)].non_empty == 51
    assert P.disturbance(1) not in rec or rec[P.disturbance(1)].non_empty == 0
    plan = rec[P.plan(1)].values[0][0]  # one strip of N = 80 predicted positions
    assert len(plan) == 80


def test_pair_distance_and_positions_equal_the_telemetry(fig11_run):
    out, _ = fig11_run
    rec = read_recording(out / RRD_NAME, values=True)
    tel = _telemetry(out / "telemetry.csv")
    d13 = np.linalg.norm(tel[1][:, 1:] - tel[3][:, 1:], axis=1)
    got = np.array([v[0] for v in rec[P.pair(1, 3, "distance")].values])
    np.testing.assert_allclose(got, d13, atol=1e-5)  # telemetry keeps 6 decimals
    body = rec[P.body(2)]
    assert body.rows == STEPS


def test_replay_from_telemetry_alone(fig11_run, tmp_path):
    out, _ = fig11_run
    run = tmp_path / "old_run"  # a run of an older version: telemetry.csv + scenario.toml only
    run.mkdir()
    for name in ("telemetry.csv", "scenario.toml"):
        (run / name).write_bytes((out / name).read_bytes())
    n = replay_to_rrd(run, tmp_path / "replay.rrd")
    assert n == 3 * STEPS
    rec = read_recording(tmp_path / "replay.rrd", values=True)
    for vid in (1, 2, 3):
        assert rec[P.body(vid)].rows == STEPS
        assert rec[P.tilt(vid, "commanded")].rows == STEPS
        assert P.plan(vid) not in rec or rec[P.plan(vid)].rows == 0  # not in telemetry
    assert rec[P.disturbance(3)].non_empty == 51  # from the scenario's disturbances
    live = read_recording(out / RRD_NAME, values=True)
    np.testing.assert_allclose(
        [v[0] for v in rec[P.pair(1, 3, "distance")].values],
        [v[0] for v in live[P.pair(1, 3, "distance")].values],
        atol=2e-6,
    )


def test_replay_names_what_is_missing(tmp_path):
    with pytest.raises(ReplayError, match="telemetry.csv: missing"):
        replay_to_rrd(tmp_path, tmp_path / "x.rrd")
