"""After the children stopped: which failed, faults.json, the merged telemetry and the report."""

from __future__ import annotations

import csv
import dataclasses
import json
import signal
import sys
from pathlib import Path
from typing import Any

from mavformation.launch.options import SwarmOptions
from mavformation.launch.supervisor import Child
from mavformation.scenario.plot_worker import PlotJob
from mavformation.scenario.report import build_report, read_tracks
from mavformation.scenario.schema import Scenario
from mavformation.scenario.telemetry import COLUMNS


def merge_telemetry(agent_dir: Path, out: Path) -> int:
    """Agents' CSVs -> one telemetry.csv sorted by (t, vehicle); returns the row count."""
    rows: list[list[str]] = []
    for f in sorted(agent_dir.glob("agent_*.csv")):
        with f.open(newline="") as fh:
            r = csv.reader(fh)
            header = next(r, None)
            if header != list(COLUMNS):
                continue
            rows.extend(row for row in r if len(row) == len(COLUMNS))
    rows.sort(key=lambda row: (float(row[0]), int(row[1])))
    with out.open("w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(COLUMNS)
        w.writerows(rows)
    return len(rows)


def fault_report(
    scenario: Scenario, opts: SwarmOptions, relays: list[Child], agents: list[Child]
) -> dict[str, Any]:
    """faults.json: the specs, each relay's counters, each agent's bus counters and misses."""
    by_vid = {c.spec.vehicle_ids[0]: c for c in relays}
    return {
        "mavlink": dataclasses.asdict(opts.mavlink_faults) if opts.mavlink_faults else None,
        "zenoh": dataclasses.asdict(opts.zenoh_faults) if opts.zenoh_faults else None,
        "relays": {
            str(v.vehicle_id): by_vid[v.vehicle_id].relay
            for v in scenario.vehicles
            if v.vehicle_id in by_vid
        },
        "agents": {
            f"agent_{vid}": {
                "bus": a.bus.get(vid, {}),
                **{
                    k: a.done.get(vid, {}).get(k)
                    for k in ("steps", "misses", "stale_steps", "own_missed")
                },
            }
            for a in agents
            for vid in a.spec.vehicle_ids
        },
    }


def failed_agents(agents: list[Child]) -> list[Child]:
    """Agents that ended other than done (0) or stopped by us (SIGTERM)."""
    return [a for a in agents if a.proc.returncode not in (0, -signal.SIGTERM)]


def collect(
    scenario: Scenario, opts: SwarmOptions, relays: list[Child], agents: list[Child], rc: int
) -> int:
    """Everything after the stop: the launcher's exit status (``rc`` or 1 if an agent failed)."""
    out = opts.out_dir
    # The plots' process imports matplotlib while the telemetry is merged, then draws each figure
    # in its own forked process (mavformation/scenario/plot_worker.py).
    plot_job = PlotJob.start() if opts.plots else None
    failed = failed_agents(agents)
    if failed and rc == 0:
        rc = 1
    for a in failed:
        print(
            f"{a.name} failed (exit {a.proc.returncode}); see {out}/{a.name}.log", file=sys.stderr
        )
    if opts.active_mavlink_faults or opts.active_zenoh_faults:
        doc = fault_report(scenario, opts, relays, agents)
        (out / "faults.json").write_text(json.dumps(doc, indent=2) + "\n")
    try:
        rows = merge_telemetry(out / "agents", out / "telemetry.csv")
        tracks = read_tracks(out / "telemetry.csv") if rows else None
        if tracks is not None:
            build_report(out, scenario, plots=False, tracks=tracks)
    except BaseException:
        if plot_job is not None:
            plot_job.cancel()
        raise
    if plot_job is not None:
        if tracks is None:
            plot_job.cancel()
        else:
            plot_job.draw(out, scenario, tracks)
    print(f"run directory: {out} ({rows} telemetry rows)")
    if rows:
        print(f"  summary: {out / 'summary.json'}")
    if rows and opts.plots:
        print(f"  plots: {out}/trajectories_xy.png, separation.png, position_time.png")
    if rows and opts.recording:  # recording.rrd from the merged telemetry (docs/view.md)
        from mavformation.view.replay import record_run

        record_run(out)
    return rc
