"""Before a swarm of real autopilots starts: everything that can refuse it, and what it needs.

``prepare_autopilots`` checks the binary, picks the instance numbers, checks every port the
autopilots, agents and the launcher's GCS link will bind, turns the scenario into a ground
start (a real autopilot boots landed), and builds each vehicle's wind schedule from the
scenario's disturbances (launch/sitl_wind.py); any problem is a PlanError naming it, before
anything starts.
"""

from __future__ import annotations

import dataclasses
import socket
from dataclasses import dataclass
from pathlib import Path

from mavformation.launch.autopilots import (
    ARDUCOPTER_ENV,
    PX4_ENV,
    AutopilotError,
    check_binary,
    free_px4_instances,
    own_ports,
)
from mavformation.launch.loopback import port_free
from mavformation.launch.options import SwarmOptions
from mavformation.launch.plan import PlanError, site_of
from mavformation.launch.sitl_wind import (
    ArduCopterQuadWind,
    SihWind,
    WindModel,
    WindRefused,
    describe,
    wind_schedule,
)
from mavformation.scenario.airframes import vehicle_params
from mavformation.scenario.load import load_scenario
from mavformation.scenario.schema import Scenario

Schedule = list[tuple[float, dict[str, float]]]


@dataclass(frozen=True)
class AutopilotPrep:
    scenario: Scenario  # as flown (a ground start)
    bin_path: Path
    instances: tuple[int, ...]
    winds: dict[int, Schedule]  # vehicle id -> its wind schedule (empty: no disturbance)
    notes: tuple[str, ...]  # what the launcher changed or chose, said once at the start


def _flag(kind: str) -> tuple[str, str]:
    return ("--px4-bin", PX4_ENV) if kind == "px4-sih" else ("--arducopter-bin", ARDUCOPTER_ENV)


def wind_model(kind: str, scenario: Scenario, kdv_n_s_m: float = 1.0) -> WindModel:
    """The simulator's wind model (defaults of its source; SIH_KDV as read from the vehicle)."""
    if kind == "px4-sih":
        return SihWind(kdv_n_s_m=kdv_n_s_m)
    return ArduCopterQuadWind(alt_amsl_m=site_of(scenario).alt_m)


def winds(scenario: Scenario, kind: str, model: WindModel) -> dict[int, Schedule]:
    """Every vehicle's wind schedule; WindRefused names a disturbance the wind cannot apply."""
    out = {}
    for v in scenario.vehicles:
        ds = [d for d in scenario.disturbances if d.vehicle_id == v.vehicle_id]
        if ds:
            try:
                out[v.vehicle_id] = wind_schedule(
                    ds, model, vehicle_params(v).mass_kg, scenario.duration_s
                )
            except WindRefused as exc:
                raise WindRefused(f"--vehicles {kind}: {exc}") from None
    return out


def ports_in_use(scenario: Scenario, opts: SwarmOptions, instances: tuple[int, ...]) -> list[str]:
    """Every port this swarm will bind that is taken already, described."""
    wanted = [("udp", opts.gcs_port, "the launcher's GCS link (--gcs-port)")]
    for k, v in zip(instances, scenario.vehicles, strict=True):
        vid = v.vehicle_id
        wanted.append(("udp", 14540 + k, f"agent {vid}'s API link"))
        wanted += [
            (p, n, f"{opts.vehicles} of vehicle {vid}") for p, n in own_ports(opts.vehicles, k)
        ]
    for j in range(len(scenario.vehicles)):
        wanted.append(("tcp", opts.zenoh_port_base + j, "a Zenoh listener (--zenoh-port-base)"))
    return [
        f"{proto.upper()} 127.0.0.1:{port} ({what})"
        for proto, port, what in wanted
        if not (tcp_listen_free(port) if proto == "tcp" else port_free(port, tcp=False))
    ]


def tcp_listen_free(port: int) -> bool:
    """Whether a TCP listener can take ``port`` on 127.0.0.1 as Zenoh and SITL do (with
    SO_REUSEADDR: the TIME_WAIT connections of a previous run do not count)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            s.bind(("127.0.0.1", port))
            s.listen(1)
        except OSError:
            return False
    return True


def as_ground_start(scenario: Scenario) -> Scenario:
    """The scenario with start = "ground", as an override (the run directory's copy says so)."""
    if not Path(scenario.source).is_file():
        return dataclasses.replace(scenario, start="ground")
    return load_scenario(scenario.source, [*scenario.overrides, 'start="ground"'])


def prepare_autopilots(scenario: Scenario, opts: SwarmOptions) -> AutopilotPrep:
    """The checks and choices of a real-autopilot swarm (PlanError on any refusal)."""
    kind = opts.vehicles
    flag, env = _flag(kind)
    try:
        bin_path = check_binary(opts.autopilot_bin, flag, env)
        n = len(scenario.vehicles)
        instances = tuple(free_px4_instances(n) if kind == "px4-sih" else range(n))
    except AutopilotError as exc:
        raise PlanError(str(exc)) from None
    notes = []
    if scenario.start != "ground":
        notes.append(f'{scenario.source}: start = "{scenario.start}" flown as "ground": the '
                     "autopilots boot landed at their homes; each agent takes its vehicle up to "
                     "its start_enu_m")  # fmt: skip
        scenario = as_ground_start(scenario)
    schedules: dict[int, Schedule] = {}
    if scenario.disturbances and opts.ignore_disturbances:
        notes.append("disturbances ignored (--ignore-disturbances): " +
                     "; ".join(describe(d) for d in scenario.disturbances))  # fmt: skip
    elif scenario.disturbances:
        try:
            schedules = winds(scenario, kind, wind_model(kind, scenario))
        except WindRefused as exc:
            raise PlanError(f"{exc}; --ignore-disturbances flies it without") from None
    busy = ports_in_use(scenario, opts, instances)
    if busy:
        raise PlanError("port in use: " + ", ".join(busy) + " (another swarm or autopilot runs "
                        "in this network namespace?)")  # fmt: skip
    return AutopilotPrep(scenario, bin_path, instances, schedules, tuple(notes))


__all__ = ["AutopilotPrep", "ports_in_use", "prepare_autopilots", "wind_model", "winds"]
