"""The launcher's options (``mavformation swarm`` flags)."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from mavformation.launch.faults import FaultSpec


@dataclass(frozen=True)
class SwarmOptions:
    lockstep: bool = False
    out_dir: Path = Path("runs/swarm")
    swarm_name: str = "default"
    # PX4 multi-vehicle SITL layout: instance i streams its API to api_port_base + i from
    # api_local_base + i, and its GCS link to gcs_port from gcs_local_base + i.
    api_port_base: int = 14540
    api_local_base: int = 14580
    gcs_port: int = 14550
    gcs_local_base: int = 18570
    zenoh_port_base: int = 7450  # agent (or host, or the secure router) j listens on + j
    lead_s: float | None = None  # real time: from the start request to t = 0 (launch/start.py)
    common_origin: bool | None = None  # None: on in lockstep (exact frames), off in real time
    stop_timeout_s: float = 10.0
    ready_timeout_s: float = 30.0  # longest wait for a relay, the vehicles or the router
    progress: bool = True
    extra_vehicle_args: tuple[str, ...] = ()
    extra_agent_args: tuple[str, ...] = ()  # appended to every agent's command (e.g. --view-*)
    recording: bool = False  # recording.rrd from the merged telemetry at collect (docs/view.md)
    plots: bool = True  # the report's PNG plots at collect (summary.json is always written)
    # Faults (mavformation/launch/faults.py). MAVLink: one UDP relay per vehicle, run by the
    # launcher, between the vehicle's API stream and its agent, the same spec in both directions;
    # the vehicles then send to relay_port_base + i (default api_port_base + 100). Zenoh: applied by
    # every agent to the neighbour states it receives. Seeds: fault_seed + vehicle index.
    mavlink_faults: FaultSpec | None = None
    zenoh_faults: FaultSpec | None = None
    relay_port_base: int | None = None
    fault_seed: int = 0
    signing_key: str | None = None  # a key FILE, or "generate" (a fresh key in the run directory)
    secure: bool = False  # Zenoh over TLS through a router with per-agent access control
    # Agents per process (docs/agent_host.md): 1 = one `mavformation agent` process per vehicle;
    # K > 1 = ceil(n / K) `mavformation agent --vehicle-ids ...` hosts of K consecutive vehicles,
    # each host one Zenoh session (secured mode: one session per agent, its own certificate).
    vehicles_per_process: int = 1
    host_drive: str = "loop"  # hosts: "loop" (one loop serves all) or "threads" (one each)
    # The vehicles (docs/real_autopilots.md): "sim" (one sim-vehicles process) or one real
    # autopilot per vehicle, "px4-sih" / "ardupilot-sitl", from ``autopilot_bin``. Their
    # disturbances are played as simulated wind (launch/sitl_wind.py) unless ignored.
    vehicles: str = "sim"
    autopilot_bin: Path | None = None
    ignore_disturbances: bool = False

    def __post_init__(self) -> None:
        if self.vehicles_per_process < 1:
            raise ValueError(f"vehicles_per_process must be >= 1, got {self.vehicles_per_process}")
        if self.host_drive not in ("loop", "threads"):
            raise ValueError(f"host_drive must be 'loop' or 'threads', got {self.host_drive!r}")
        if self.vehicles not in ("sim", "px4-sih", "ardupilot-sitl"):
            raise ValueError(
                f"vehicles must be sim, px4-sih or ardupilot-sitl, got {self.vehicles!r}"
            )
        if not self.stop_timeout_s > 0 or not self.ready_timeout_s > 0:
            raise ValueError("stop_timeout_s and ready_timeout_s must be > 0 s")

    @property
    def real_autopilots(self) -> bool:
        return self.vehicles != "sim"

    @property
    def active_mavlink_faults(self) -> FaultSpec | None:
        f = self.mavlink_faults
        return f if f is not None and f.active else None

    @property
    def active_zenoh_faults(self) -> FaultSpec | None:
        f = self.zenoh_faults
        return f if f is not None and f.active else None

    @property
    def relay_base(self) -> int:
        return self.relay_port_base if self.relay_port_base else self.api_port_base + 100
