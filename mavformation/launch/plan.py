"""The swarm as a plan: every child's command line, ports and files, from the scenario (pure).

``plan_swarm`` writes nothing and starts nothing; the supervisor starts the plan's children in
its order (relays, vehicles, router, agents), each group once the previous one is ready, and
stops them in ``STOP_ORDER``. Ports follow PX4's multi-vehicle SITL layout: vehicle instance i
streams its API to 14540 + i (through a fault relay on 14640 + i when there are MAVLink faults)
and its GCS link to 14550; agent (or host) j listens for Zenoh on 7450 + j.
"""

from __future__ import annotations

import dataclasses
import math
import sys
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

from mavformation.core.frames import enu_to_ned
from mavformation.launch.autopilots import AGENT_AUTOPILOT, READY_TEXT, autopilot_children
from mavformation.launch.faults import FaultSpec
from mavformation.launch.options import SwarmOptions
from mavformation.launch.start import START_AFTER_READY_S, START_WAIT_S
from mavformation.scenario.airframes import vehicle_params
from mavformation.scenario.schema import Scenario
from mavlink_common.geo import GeoPoint, LatLonAlt

Role = Literal["relay", "vehicles", "router", "agent"]
START_ORDER: tuple[Role, ...] = ("relay", "vehicles", "router", "agent")
# Agents first: they hand their vehicles back (HOLD) and flush; then the vehicles; then what
# only carries traffic.
STOP_ORDER: tuple[tuple[Role, ...], ...] = (("agent",), ("vehicles",), ("router", "relay"))


class PlanError(ValueError):
    """Options that cannot fly this scenario (a message for a person, naming the rule)."""


@dataclass(frozen=True)
class ChildSpec:
    """One child process: its log is ``<name>.log``; ready after its ready line(s)
    (mavformation/launch/readiness.py): one per vehicle for an agent (host), else one."""

    name: str
    role: Role
    cmd: tuple[str, ...]
    vehicle_ids: tuple[int, ...] = ()
    await_ready: bool = True  # the next group starts only once this child is ready
    cwd: Path | None = None  # its working directory (None: the launcher's)
    env: tuple[tuple[str, str], ...] = ()  # added to the launcher's environment
    ready_text: str | None = None  # ready once a stdout line contains this (no ready line)
    takes_start: bool = False  # stdin is a pipe: t = 0 is handed to it (launch/start.py)

    @property
    def ready_count(self) -> int:
        return len(self.vehicle_ids) if self.role == "agent" else 1


@dataclass(frozen=True)
class RunFiles:
    """The files a plan refers to, made before it by ``launch.run.prepare_files``."""

    out_dir: Path
    scenario_file: Path  # the scenario as flown
    spec_file: Path  # sim-vehicles --spec (the plan's ``vehicle_spec``)
    signing_key: Path | None = None
    router_config: Path | None = None  # secured mode
    agent_zenoh_configs: Mapping[int, Path] = field(default_factory=dict)  # secured mode
    autopilot_bin: Path | None = None  # real autopilots: the checked binary
    autopilot_instances: tuple[int, ...] = ()  # real autopilots: each vehicle's instance number

    @property
    def agents_dir(self) -> Path:
        return self.out_dir / "agents"


@dataclass(frozen=True)
class SwarmPlan:
    children: tuple[ChildSpec, ...]
    vehicle_spec: dict[str, Any]  # the document to write to RunFiles.spec_file
    lead_s: float  # from the start request to t = 0 [s] (launch/start.py); lockstep: 0
    wall_bound_s: float  # every relay ends by itself after this
    launcher_starts: bool = False  # t = 0 given once every agent is ready (launch/start.py)

    def of(self, *roles: Role) -> tuple[ChildSpec, ...]:
        return tuple(c for c in self.children if c.role in roles)


def fault_flags(prefix: str, spec: FaultSpec) -> list[str]:
    """``--{prefix}loss ...`` flags that rebuild ``spec`` (the agent's and the CLI's flags)."""
    out = []
    for f in ("loss", "delay_ms", "jitter_ms", "duplicate", "reorder", "corrupt"):
        v = getattr(spec, f)
        if v:
            out += [f"--{prefix}{f.replace('_', '-')}", repr(v)]
    return out


def vehicle_spec(scenario: Scenario, mission_start_s: float | None) -> dict[str, Any]:
    """The sim-vehicles --spec document (docs/mavlink.md) for a scenario; ``mission_start_s``
    None: none (given on stdin later, sim-vehicles --start-from-stdin)."""
    yaw_ned = math.pi / 2 - scenario.controller.heading_enu_rad
    vehicles = []
    for i, v in enumerate(scenario.vehicles):
        dist = []
        for d in scenario.disturbances:
            if d.vehicle_id != v.vehicle_id:
                continue
            f = [float(x) for x in enu_to_ned(d.force_enu_n)]
            item: dict[str, Any] = {"kind": d.kind, "start_s": d.start_s}
            if d.kind == "gust":
                item.update(amplitude_ned_n=f, frequency_hz=d.frequency_hz)
            else:
                item["force_ned_n"] = f
            if d.kind == "ramp":
                item["ramp_s"] = d.ramp_s
            if math.isfinite(d.end_s):
                item["end_s"] = d.end_s
            dist.append(item)
        params = {
            k: (list(val) if isinstance(val, tuple) else val)
            for k, val in dataclasses.asdict(vehicle_params(v)).items()
        }
        vehicles.append(
            {
                "sysid": v.vehicle_id,
                "instance": i,
                "start_ned_m": [float(x) for x in enu_to_ned(v.start_enu_m)],
                "yaw_rad": yaw_ned,
                "profile": v.profile,
                "params": params,
                "disturbances": dist,
            }
        )
    w = site_of(scenario)
    doc: dict[str, Any] = {
        "version": 1,
        "world": {"lat_deg": w.lat_deg, "lon_deg": w.lon_deg, "alt_m": w.alt_m},
        "mission_start_s": mission_start_s,
        "vehicles": vehicles,
    }
    if mission_start_s is None:
        del doc["mission_start_s"]
    return doc


# Where the launcher boots the vehicles of a scenario whose world is derived from a vehicle
# (world = "from_vehicle"): PX4 SITL's default home, as an unplaced autopilot would be.
UNPLACED_SITE = GeoPoint(47.397742, 8.545594, 488.0)


def site_of(scenario: Scenario) -> LatLonAlt:
    """The [world] the launcher places its vehicles in (UNPLACED_SITE when it is derived)."""
    return UNPLACED_SITE if scenario.world.from_vehicle is not None else scenario.world


def check_options(scenario: Scenario, opts: SwarmOptions) -> None:
    """PlanError if these options cannot fly this scenario (before any file is written)."""
    if opts.real_autopilots:
        flag = f"--vehicles {opts.vehicles}"
        why = next((w for bad, w in (
            (opts.lockstep, "--lockstep (a real autopilot runs on its own clock)"),
            (opts.vehicles_per_process > 1, "--vehicles-per-process > 1"),
            (opts.active_mavlink_faults is not None, "--mavlink-* faults (the autopilots "
             "choose their own ports; no relay in between)"),
            (opts.signing_key is not None, "--signing-key (the autopilots hold no key)"),
        ) if bad), None)  # fmt: skip
        if why is not None:
            raise PlanError(f"{flag}: cannot be flown with {why}")
    if scenario.world.from_vehicle is not None and opts.lockstep:
        raise PlanError(
            f'{scenario.source}: world: "from_vehicle" needs each vehicle\'s own origin, and '
            "--lockstep flies one common origin (to reproduce the offline run exactly): give "
            "[world] for --lockstep"
        )
    if scenario.start == "ground" and opts.lockstep:
        raise PlanError(
            f"{scenario.source}: start: a ground start needs real time (the vehicles' own "
            'takeoff runs on their clock); use start = "air" for --lockstep'
        )


def launcher_starts(opts: SwarmOptions) -> bool:
    """Whether the launcher gives t = 0 (launch/start.py): real time on sim-vehicles. Lockstep's
    t = 0 is step 0; real autopilots agree theirs over Zenoh (agent/mission_clock.py)."""
    return not opts.lockstep and not opts.real_autopilots


def mission_lead_s(scenario: Scenario, opts: SwarmOptions) -> float:
    """Vehicle seconds from the launcher's start request (sent once every agent is ready, and a
    ground start has climbed) to t = 0; lockstep: 0."""
    if opts.lockstep:
        return 0.0
    return START_AFTER_READY_S if opts.lead_s is None else opts.lead_s


def wall_bound_s(scenario: Scenario, opts: SwarmOptions, lead_s: float) -> float:
    """A bound on the relays' wall time, so that they end by themselves even if the launcher is
    killed with SIGKILL. sim-vehicles and the agents have none: they end with their parent
    (``--exit-with-parent``) or when told; a wall bound guessed from the mission's length ended
    a 50-vehicle swarm mid-mission on a machine too loaded to fly it in real time."""
    if opts.lockstep:
        return 3.0 * scenario.duration_s + 120.0
    # a loaded machine runs them slow; the start comes at most START_WAIT_S after the agents'
    return 2.0 * (START_WAIT_S + lead_s + scenario.duration_s) + 60.0


def plan_swarm(
    scenario: Scenario, opts: SwarmOptions, files: RunFiles, python: str = sys.executable
) -> SwarmPlan:
    """Every child of the swarm, in start order; PlanError for options that cannot fly."""
    check_options(scenario, opts)
    if opts.secure and files.router_config is None:
        raise PlanError("secure: the plan needs the router's config (RunFiles.router_config)")
    lead = mission_lead_s(scenario, opts)
    bound = wall_bound_s(scenario, opts, lead)
    n = len(scenario.vehicles)
    ids = [v.vehicle_id for v in scenario.vehicles]
    mav_faults = opts.active_mavlink_faults
    children: list[ChildSpec] = []
    if mav_faults is not None:
        # One relay process per vehicle (its own interpreter: a relay thread sharing the
        # launcher's GIL adds tens of ms of jitter on a loaded machine).
        for i, vid in enumerate(ids):
            rcmd = (
                python, "-m", "mavformation.launch.udp_relay",
                "--listen", f"127.0.0.1:{opts.relay_base + i}",
                "--forward", f"127.0.0.1:{opts.api_port_base + i}",
                "--seed", str(2 * (opts.fault_seed + i)), "--duration", f"{bound:.0f}",
                *fault_flags("", mav_faults),
            )  # fmt: skip
            children.append(ChildSpec(f"relay_{vid}", "relay", rcmd, (vid,)))
    if opts.real_autopilots:
        assert files.autopilot_bin is not None, "prepare_files checks the binary"
        aps = autopilot_children(
            opts.vehicles, files.autopilot_bin, site_of(scenario),
            [(v.vehicle_id, v.start_enu_m) for v in scenario.vehicles],
            files.autopilot_instances, files.out_dir, opts.gcs_port,
        )  # fmt: skip
        for ap, vid in zip(aps, ids, strict=True):
            children.append(ChildSpec(ap.name, "vehicles", ap.cmd, (vid,), cwd=ap.cwd, env=ap.env,
                                      ready_text=READY_TEXT[opts.vehicles]))  # fmt: skip
        api_ports = [ap.api_port for ap in aps]
    else:
        vcmd = _vehicles_cmd(scenario, opts, files, python)
        children.append(ChildSpec("sim-vehicles", "vehicles", vcmd, tuple(ids),
                                  takes_start=launcher_starts(opts)))  # fmt: skip
        api_ports = [opts.api_port_base + i for i in range(n)]
    if opts.secure:
        rcmd = (python, "-m", "mavformation.cli", "router", "--config", str(files.router_config))
        children.append(ChildSpec("zenoh-router", "router", rcmd))
    k = opts.vehicles_per_process
    groups = [list(range(n))[g : g + k] for g in range(0, n, k)]
    # Peers: agent i (k = 1) or host h (k > 1, one Zenoh session each) listens on base + i / h.
    endpoints = [f"tcp/127.0.0.1:{opts.zenoh_port_base + j}" for j in range(len(groups))]
    for h, group in enumerate(groups):
        vids = tuple(ids[i] for i in group)
        acmd = _agent_cmd(opts, files, python, [api_ports[i] for i in group], vids, h, endpoints)
        name = f"agent_{vids[0]}" if k == 1 else f"agents_{vids[0]}-{vids[-1]}"
        # Agents are not awaited here: each connects and waits for its neighbours by itself; in
        # real time on sim-vehicles their ready lines then gate t = 0 (launch/start.py).
        children.append(ChildSpec(name, "agent", acmd, vids, await_ready=False,
                                  takes_start=launcher_starts(opts)))  # fmt: skip
    starts = launcher_starts(opts)
    spec = vehicle_spec(scenario, None if starts else lead)
    return SwarmPlan(tuple(children), spec, lead, bound, starts)


def _vehicles_cmd(
    scenario: Scenario, opts: SwarmOptions, files: RunFiles, python: str
) -> tuple[str, ...]:
    api_base = opts.relay_base if opts.active_mavlink_faults else opts.api_port_base
    cmd = [python, "-m", "sim_vehicles.cli", "--spec", str(files.spec_file)]
    if scenario.start != "ground":
        cmd.append("--in-air")
    cmd += [
        "--api-port-base", str(api_base), "--api-local-base", str(opts.api_local_base),
        "--gcs-port", str(opts.gcs_port), "--gcs-local-base", str(opts.gcs_local_base),
        "--tlog", str(files.out_dir / "tlog"), "--exit-with-parent",
    ]  # fmt: skip
    if opts.lockstep:
        cmd += ["--lockstep", "--lockstep-timeout", "2.0"]
    else:
        cmd.append("--start-from-stdin")  # t = 0 once every agent is ready (launch/start.py)
    if opts.lockstep if opts.common_origin is None else opts.common_origin:
        cmd.append("--common-origin")
    cmd += list(opts.extra_vehicle_args)
    if files.signing_key is not None:
        cmd += ["--signing-key", str(files.signing_key)]
    return tuple(cmd)


def _agent_cmd(
    opts: SwarmOptions,
    files: RunFiles,
    python: str,
    ports: list[int],
    vids: tuple[int, ...],
    me: int,
    endpoints: list[str],
) -> tuple[str, ...]:
    """The agent (one vehicle) or agent host (``--vehicle-ids``) of vehicles ``vids``, their
    vehicles' API links on ``ports``; ``me``: its index among the Zenoh peers."""
    cmd = [python, "-m", "mavformation.cli", "agent", str(files.scenario_file)]
    if opts.vehicles_per_process == 1:
        cmd += ["--vehicle-id", str(vids[0]), "--api-port", str(ports[0])]
    else:
        cmd += ["--vehicle-ids", ",".join(map(str, vids)), "--api-ports",
                ",".join(map(str, ports)), "--host-drive", opts.host_drive]  # fmt: skip
    cmd += ["--swarm", opts.swarm_name, "--out", str(files.agents_dir), "--exit-with-parent"]
    if opts.real_autopilots:
        # t = 0 agreed over Zenoh (the autopilots boot on their own clocks); the disturbances
        # are the launcher's wind (launch/sitl_gcs.py), or ignored as asked.
        slow = opts.vehicles == "ardupilot-sitl"  # its EKF origin ~20-45 s after boot
        cmd += ["--autopilot", AGENT_AUTOPILOT[opts.vehicles], "--disturbances", "ignore",
                "--clock-wait-s", "120" if slow else "60",
                "--neighbour-wait-s", "120" if slow else "30",
                "--world-wait-s", "120" if slow else "30"]  # fmt: skip
    elif not opts.lockstep:  # t = 0 from the launcher once every agent is ready (launch/start.py)
        cmd += ["--start-from-stdin", "--clock-wait-s", f"{START_WAIT_S:g}"]
    if opts.secure:  # one session per agent, each with its own certificate
        for vid in vids:
            cmd += ["--zenoh-mode", "client", "--zenoh-config", str(files.agent_zenoh_configs[vid])]
    else:
        cmd += ["--zenoh-listen", endpoints[me]]
        cmd += [a for j, ep in enumerate(endpoints) if j != me for a in ("--zenoh-connect", ep)]
    if files.signing_key is not None:
        cmd += ["--signing-key", str(files.signing_key)]
    if opts.lockstep:
        cmd.append("--lockstep")
    cmd += list(opts.extra_agent_args)
    zf = opts.active_zenoh_faults
    if zf is not None:
        cmd += [
            *fault_flags("zenoh-", zf),
            "--fault-seed",
            str(opts.fault_seed + me * opts.vehicles_per_process),
        ]
    return tuple(cmd)
