"""paper_fig9b.toml through ``mavformation swarm --lockstep`` equals the offline run.

With the exact solver on the realistic ``px4`` profile (tests/support/offline_twin.py: PROFILE),
the SIL default: the launcher writes the profile into the sim-vehicles spec, the vehicles fly
PX4's inner loop on the SIH airframe and advertise MPC_THR_HOVER = 0.5, from which the agents
learn their thrust scale, as the offline link does. With OSQP on the paper's plant, which also
checks Fig 9(b)'s bound (the paper's figure: on ``px4`` the controller does not hold it,
tests/support/offline_twin.py).

Real processes: one sim-vehicles (3 vehicles, lockstep), three ``mavformation agent`` processes
joined by Zenoh peers on 127.0.0.1, the launcher merging their telemetry. Lockstep performs the
offline runner's steps across processes (docs/lockstep.md), so the trajectories must agree within
1 mm (issue 4): what is left is float32 rounding on the MAVLink fields that the offline link
models, and the frame mapping through GPS_GLOBAL_ORIGIN (the launcher gives lockstep a common
origin). With the exact solver (DAQP) the runs agree to the telemetry's 1e-6 m; with OSQP, the
default, within 2 mm (tests/support/offline_twin.py: OSQP_EQUAL_M, why).
"""

from __future__ import annotations

import json
from pathlib import Path
from types import SimpleNamespace

import pytest

pytestmark = [pytest.mark.integration, pytest.mark.timeout(180)]

MISSION_S = 25.0  # paper_fig9b.toml duration_s
BOUND_TOL_M = 0.015  # tests/test_paper_figures.py: vehicle 2 stays >= 3.45 - 1.5 cm after 6 s


def test_lockstep_swarm_with_the_exact_solver_is_the_offline_run(
    tmp_path: Path, offline_fig9b_exact: Path, sil: SimpleNamespace
) -> None:
    # Exact whatever the load: vehicles 1 and 3 have no rule, so their agents wait for no one
    # and may run many steps ahead of vehicle 2's (256 and more on a loaded machine); vehicle 2
    # must still solve each step with vehicle 1's state of that step (the lockstep bus keeps
    # every step a lookup may need: tests/adapters/test_neighbour_table.py).
    ports = sil.port_block(0)
    out = tmp_path / "sil"
    cmd, how = sil.swarm_cli_cmd(
        sil.FIG9B, out, ports, "it-lockstep-exact", lockstep=True, sets=sil.EXACT
    )
    rc, wall_s = sil.run_bounded(cmd, tmp_path / "swarm.log", timeout_s=120)
    assert rc == 0, (tmp_path / "swarm.log").read_text()
    diff_m, only = sil.compare_runs(offline_fig9b_exact, out / "telemetry.csv")
    assert not only, f"rows in one run only: {sorted(only)[:10]}"
    print(f"ran: {how}; lockstep vs offline, DAQP: max |difference| = {diff_m * 1e3:.4f} mm")
    assert diff_m <= sil.EXACT_EQUAL_M


def test_lockstep_swarm_equals_offline_and_keeps_the_constraint(
    tmp_path: Path, offline_fig9b: Path, sil: SimpleNamespace
) -> None:
    ports = sil.port_block(0)
    out = tmp_path / "sil"
    cmd, how = sil.swarm_cli_cmd(
        sil.FIG9B, out, ports, "it-lockstep", lockstep=True, profile=None, plots=True
    )
    rc, wall_s = sil.run_bounded(cmd, tmp_path / "swarm.log", timeout_s=120)
    log = (tmp_path / "swarm.log").read_text()
    print(f"ran: {how}; exit {rc} after {wall_s:.1f} s")
    assert rc == 0, log
    # The launcher's report, plots included (the other SIL tests run with --no-plots).
    for name in ("summary.json", "trajectories_xy.png", "separation.png", "position_time.png"):
        assert (out / name).stat().st_size > 0, name

    # Every row (t, vehicle) in both runs, positions within OSQP_EQUAL_M.
    diff_m, only = sil.compare_runs(offline_fig9b, out / "telemetry.csv")
    assert not only, f"rows in one run only: {sorted(only)[:10]}"
    rows = len(sil.read_tracks(out / "telemetry.csv")[1])
    print(
        f"lockstep vs offline: {3 * rows} rows, max |position difference| = {diff_m * 1e3:.3f} mm"
    )
    assert diff_m <= sil.OSQP_EQUAL_M

    # Every step was taken in lockstep: no agent solved without its neighbours' states of the
    # step, no vehicle advanced on a timeout during the mission (a vehicle whose agent has
    # finished may time out once before the launcher stops it: steps beyond the mission's).
    for vid in (1, 2, 3):
        done = sil.read_agent_log(out / f"agent_{vid}.log").done
        assert done is not None and done["misses"] == 0, done
        assert done["steps"] == rows
    summary_line = next(
        ln for ln in (out / "sim-vehicles.log").read_text().splitlines() if ln.startswith("SUMMARY")
    )
    vehicles = json.loads(summary_line.removeprefix("SUMMARY "))
    for vid, counts in vehicles["vehicles"].items():
        assert counts.get("lockstep_miss", 0) <= counts["steps"] - rows, (vid, counts)

    # The SIL run's own summary: vehicle 2 kept D = [0, 1.45, 0] from vehicle 1.
    summary = json.loads((out / "summary.json").read_text())
    tr2 = sil.read_tracks(out / "telemetry.csv")[2]
    y_min = float(tr2[tr2[:, 0] >= 6.0, 2].min())
    print(
        f"SIL summary: max constraint violation {summary['max_constraint_violation_m'] * 1e3:.2f}"
        " mm (rule on from 5 s);"
        f" vehicle 2 min y after 6 s = {y_min:.4f} m (bound 3.45 m)"
    )
    assert y_min >= 3.45 - BOUND_TOL_M
    assert summary["max_constraint_violation_m"] <= BOUND_TOL_M
    assert summary["qp_failures"] == 0

    # Real-time factor: mission seconds per wall second, end to end (start-up, handshakes,
    # report and plots included), and while stepping: from the vehicle's tlog, the wall time
    # between the first step's state and the mission's last.
    t_first, t_last = _stepping_wall_s(out / "tlog" / "vehicle_1.tlog", MISSION_S)
    rtf_stepping = MISSION_S / (t_last - t_first)
    print(
        f"lockstep real-time factor: {MISSION_S / wall_s:.2f} end to end ({wall_s:.1f} s wall),"
        f" {rtf_stepping:.2f} while stepping ({t_last - t_first:.1f} s)"
    )
    assert rtf_stepping > 0


def _stepping_wall_s(tlog: Path, mission_s: float) -> tuple[float, float]:
    """Wall (tlog) times of the first LOCAL_POSITION_NED after t = 0 and of the one at the end."""
    from pymavlink import mavutil

    m = mavutil.mavlink_connection(str(tlog))
    first = last = None
    while (msg := m.recv_match(type="LOCAL_POSITION_NED")) is not None:
        if msg.get_srcSystem() != 1 or msg.time_boot_ms == 0:
            continue
        if first is None:
            first = msg._timestamp
        if msg.time_boot_ms >= round(mission_s * 1000):
            last = msg._timestamp
            break
    m.close()
    assert first is not None and last is not None, f"{tlog}: no stepping states"
    return first, last
