"""paper_fig9b in real time (the launcher's default) keeps its constraint and converges.

A 10.5 s variant of paper_fig9b.toml (the disturbance kept: -1.4 N on vehicle 2 from 8 s) through
``run_swarm`` in this process, with every port of the test's own block: one sim-vehicles process
stepping on the wall clock, three agents solving on every LOCAL_POSITION_NED, Zenoh peers. The
agents fly in two hosts (``--vehicles-per-process 2``: {1, 2} sharing a Zenoh session, {3} alone,
as a one-agent process is a host of one, docs/agent_host.md), so this one flight checks both.
On the paper's plant, not the SIL default ``px4`` profile (tests/support/offline_twin.py:
PROFILE): the checks are Fig 9(b)'s own numbers, which the controller does not hold on ``px4``
offline either.

Tolerances:
- Constraint: vehicle 2 keeps |y2 - y1| >= 1.45 m - 3 cm while its rule is on (from 5 s), i.e.
  y2 >= 3.45 - 0.03 m. Twice the offline/lockstep 1.5 cm (tests/test_paper_figures.py): in real
  time the command reaches the vehicle ~2 ms after the measurement (lockstep: before the step),
  neighbours' states are up to one step older than one's own, and each vehicle's frame comes
  from its own GPS_GLOBAL_ORIGIN, quantised to 1e-7 deg (< 1 cm, docs/agent_mavlink.md).
- Convergence: every vehicle within 5 cm of its reference on [7, 8) s, before the push at 8 s
  (the paper's Fig 8 figure).
"""

from __future__ import annotations

import json
import time
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from mavformation.launch.swarm import run_swarm
from mavformation.scenario.load import load_scenario

pytestmark = [pytest.mark.integration, pytest.mark.timeout(180)]

# 10.5 s: the push's dip is all in [8, 10) s (offline: within 1 cm of 3.45 m from 8.38 s, least
# 3.4443 m at 8.76 s; from 10 s on y2 >= 3.4865 m, 3.7 cm clear of the bound, back at 3.50 m by
# 12 s), and Fig 8's convergence is checked on [7, 8) s.
DURATION_S = 10.5
SEP_TOL_M = 0.03
CONVERGED_M = 0.05


@pytest.fixture(scope="module")
def realtime_run(tmp_path_factory: pytest.TempPathFactory, sil: SimpleNamespace) -> Path:
    tmp = tmp_path_factory.mktemp("realtime")
    src = sil.scenario_variant(sil.FIG9B, tmp / "fig9b_10s.toml", duration_s=DURATION_S)
    ports = sil.port_block(1)
    out = tmp / "sil"
    t0 = time.monotonic()
    opts = ports.swarm_options(out, "it-realtime", progress=False, vehicles_per_process=2)
    rc = run_swarm(load_scenario(src), opts)
    print(f"real-time run, K = 2: exit {rc}, {time.monotonic() - t0:.1f} s wall for {DURATION_S} s")
    assert rc == 0, [p.read_text()[-2000:] for p in sorted(out.glob("*.log"))]
    assert sorted(p.name for p in out.glob("agent*.log")) == ["agents_1-2.log", "agents_3-3.log"]
    return out


HOST_LOG = {1: "agents_1-2.log", 2: "agents_1-2.log", 3: "agents_3-3.log"}


def _mission(track: np.ndarray) -> np.ndarray:
    """Rows of the mission proper (t > 0, one per step)."""
    return track[track[:, 0] > 0.0]


def test_realtime_keeps_the_separation_constraint(realtime_run: Path, sil: SimpleNamespace) -> None:
    sc = load_scenario(realtime_run / "scenario.toml")
    tr = {vid: _mission(t) for vid, t in sil.read_tracks(realtime_run / "telemetry.csv").items()}
    checked = 0
    for v in sc.vehicles:
        for rule in v.collision:
            if not rule.enabled:
                continue
            a, b = tr[v.vehicle_id], tr[rule.neighbour_id]
            # Same instants (one process steps every vehicle together); in real time an agent
            # that is late skips a state, so compare on the steps both answered.
            _, ia, ib = np.intersect1d(a[:, 0], b[:, 0], return_indices=True)
            print(f"vehicles {v.vehicle_id}, {rule.neighbour_id}: {len(ia)} common steps")
            assert len(ia) >= 0.8 * (DURATION_S * 50 + 1)
            a, b = a[ia], b[ib]
            on = a[:, 0] >= rule.active_from_s
            for ax in range(3):
                if rule.d_m[ax] > 0:
                    sep = float(np.min(np.abs(a[on, 1 + ax] - b[on, 1 + ax])))
                    print(
                        f"vehicle {v.vehicle_id} vs {rule.neighbour_id} axis {'xyz'[ax]}: min"
                        f" separation {sep:.4f} m (D = {rule.d_m[ax]} m, tolerance {SEP_TOL_M} m)"
                    )
                    assert sep >= rule.d_m[ax] - SEP_TOL_M
                    checked += 1
    assert checked == 1  # paper_fig9b: vehicle 2 against vehicle 1 along y
    y2 = tr[2][tr[2][:, 0] >= 5.0, 2]
    print(f"vehicle 2 min y while its rule is on: {y2.min():.4f} m (bound 3.45 m)")
    assert y2.min() >= 3.45 - SEP_TOL_M
    # ... and the push really leaned on the constraint: it took vehicle 2 to within 1 cm of it.
    assert y2.min() < 3.45 + 0.01
    summary = json.loads((realtime_run / "summary.json").read_text())
    assert summary["max_constraint_violation_m"] <= SEP_TOL_M
    assert summary["qp_failures"] == 0


def test_realtime_formation_converges_before_the_push(
    realtime_run: Path, sil: SimpleNamespace
) -> None:
    for vid, t in sil.read_tracks(realtime_run / "telemetry.csv").items():
        t = _mission(t)
        window = (t[:, 0] >= 7.0) & (t[:, 0] < 8.0)
        err = np.linalg.norm(t[window, 1:4] - t[window, 4:7], axis=1)
        print(f"vehicle {vid}: max tracking error on [7, 8) s = {err.max() * 100:.2f} cm")
        # 50 steps at 50 Hz; an agent that falls behind (a loaded machine) skips states.
        assert window.sum() >= 25
        assert err.max() <= CONVERGED_M


def test_realtime_agents_report_their_steps(realtime_run: Path, sil: SimpleNamespace) -> None:
    """Each agent's done line: steps answered and their latency (LOCAL_POSITION_NED arrival ->
    SET_ATTITUDE_TARGET sent), printed; the latency's figures are benchmarks (make bench-sil)."""
    for vid in (1, 2, 3):
        log = sil.read_agent_log(realtime_run / HOST_LOG[vid], vehicle=vid)
        assert log.ready == [{"ready": "agent", "vehicle": vid}]  # the launcher's protocol
        assert log.done is not None, log.text[-10:]
        lat = log.done["latency_ms"]
        print(
            f"agent {vid}: step latency p50 {lat['p50_ms']:.2f} ms, p99 {lat['p99_ms']:.2f} ms,"
            f" max {lat['max_ms']:.2f} ms over {lat['n']:.0f} steps"
        )
        steps = DURATION_S * 50 + 1
        print(
            f"agent {vid}: {log.done['steps']} steps answered ({steps:.0f} in the mission),"
            f" own states missed: {log.done.get('own_missed', 'n/a')}"
        )
        assert lat["n"] >= 0.9 * steps  # late agents skip states rather than queue them


def test_realtime_telemetry_starts_at_the_start_positions(
    realtime_run: Path, sil: SimpleNamespace
) -> None:
    """t = 0 is given by the launcher once every agent is ready (mavformation/launch/start.py), so
    every agent's first row is its start at t = 0 however long the agents took to get ready (a
    loaded machine: with a fixed lead after the vehicles' boot, a late agent began after t = 0)."""
    sc = load_scenario(realtime_run / "scenario.toml")
    tr = sil.read_tracks(realtime_run / "telemetry.csv")
    for v in sc.vehicles:
        t = tr[v.vehicle_id]
        at0 = int(np.sum(t[:, 0] == 0.0))
        # one row per (t, vehicle), as offline and in lockstep (none: the first row's t is said)
        assert at0 == 1, f"vehicle {v.vehicle_id}: {at0} rows at t = 0, first at {t[0, 0]} s"
        drift = float(np.linalg.norm(t[t[:, 0] == 0.0][-1, 1:4] - np.array(v.start_enu_m)))
        print(f"vehicle {v.vehicle_id}: {at0} rows at t = 0, {drift * 100:.1f} cm from start there")
        assert drift <= 0.01  # origin quantisation (< 1 cm) only
