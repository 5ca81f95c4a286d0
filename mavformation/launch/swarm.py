"""`mavformation swarm SCENARIO.toml`: the SIL swarm in one command.

Starts one `sim-vehicles` process hosting every vehicle of the scenario (PX4 SITL ports: API
14540+i, GCS 14550), one `mavformation agent` process per vehicle, joined by Zenoh peers on
loopback; shows live progress; at the end (or on Ctrl-C) stops the agents first (they hand their
vehicles back and flush), then the vehicles; merges the agents' telemetry into the same run
directory as the offline runner (telemetry.csv, summary.json, plots). Exits non-zero if any
child failed. The launcher itself is mavformation/launch/ (plan, supervisor, collect).
"""

from __future__ import annotations

from mavformation.launch.collect import merge_telemetry
from mavformation.launch.options import SwarmOptions
from mavformation.launch.plan import fault_flags, vehicle_spec
from mavformation.launch.run import run_swarm

__all__ = ["SwarmOptions", "fault_flags", "merge_telemetry", "run_swarm", "vehicle_spec"]
