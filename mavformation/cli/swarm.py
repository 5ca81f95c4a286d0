"""`mavformation swarm`: the SIL swarm in one command."""

from __future__ import annotations

import argparse
import dataclasses
import sys
from pathlib import Path

from mavformation.cli.common import PROFILES, positive_int, scenario_overrides
from mavformation.launch.udp_relay import add_fault_arguments, fault_spec_from_args
from mavformation.scenario.load import load_scenario, require_mavlink_ids


def _cmd_swarm(args: argparse.Namespace) -> int:
    from mavformation.launch.swarm import SwarmOptions, run_swarm
    from mavformation.view.cli import swarm_view

    for given, kind in ((args.px4_bin, "px4-sih"), (args.arducopter_bin, "ardupilot-sitl")):
        if given and args.vehicles != kind:
            flag = "--px4-bin" if kind == "px4-sih" else "--arducopter-bin"
            print(f"error: {flag} flies only with --vehicles {kind}", file=sys.stderr)
            return 2
    if args.vehicles != "sim":  # the autopilots bind 0.0.0.0: a loopback-only namespace
        from mavformation.launch.autopilots import ensure_netns

        ensure_netns([sys.executable, "-m", "mavformation.cli", *getattr(args, "argv", [])])
    scenario = load_scenario(args.scenario, scenario_overrides(args))
    require_mavlink_ids(scenario)  # over MAVLink a vehicle id is its system id
    tail = "_sil" if args.vehicles == "sim" else "_" + args.vehicles.replace("-", "_")
    out = Path(args.out) if args.out else Path("runs") / (scenario.name + tail)
    try:
        mav_faults = fault_spec_from_args(args, "mavlink-")
        zenoh_faults = fault_spec_from_args(args, "zenoh-")
    except ValueError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    opts = SwarmOptions(
        lockstep=args.lockstep,
        out_dir=out,
        swarm_name=args.swarm,
        api_port_base=args.api_port_base,
        api_local_base=args.api_local_base,
        gcs_port=args.gcs_port,
        gcs_local_base=args.gcs_local_base,
        zenoh_port_base=args.zenoh_port_base,
        progress=not args.quiet,
        mavlink_faults=mav_faults if mav_faults.active else None,
        zenoh_faults=zenoh_faults if zenoh_faults.active else None,
        fault_seed=args.fault_seed,
        signing_key=args.signing_key,
        secure=args.secure,
        vehicles_per_process=args.vehicles_per_process,
        host_drive=args.host_drive,
        vehicles=args.vehicles,
        autopilot_bin=_autopilot_bin(args),
        ignore_disturbances=args.ignore_disturbances,
        recording=not args.no_recording,
        plots=not args.no_plots,
    )
    view_args, close_view = swarm_view(args, scenario)  # --view (docs/view.md)
    try:
        rc = run_swarm(scenario, dataclasses.replace(opts, extra_agent_args=view_args))
    finally:
        close_view()
    args.skip_teardown = True  # every child reaped, the run directory written (cli/main.py)
    return rc


def _autopilot_bin(args: argparse.Namespace) -> Path | None:
    given = {"px4-sih": args.px4_bin, "ardupilot-sitl": args.arducopter_bin}.get(args.vehicles)
    return Path(given) if given else None


def add_swarm_parser(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    from mavformation.view import cli as view_cli

    sw = sub.add_parser("swarm", help="the SIL swarm: vehicles + one agent per vehicle + Zenoh")
    sw.add_argument("scenario")
    sw.add_argument(
        "--set", action="append", default=[], metavar="KEY=VALUE",
        help="override a scenario value, e.g. controller.neighbour_prediction=constant_velocity",
    )  # fmt: skip
    sw.add_argument(
        "--profile", choices=PROFILES, metavar="NAME",
        help="fly every vehicle on this profile and model its inner loop in the MPC: "
        "ideal, px4, arducopter (--set items first; docs/vehicle_profiles.md)",
    )  # fmt: skip
    sw.add_argument(
        "--lockstep", action="store_true", help="advance in lockstep, as fast as it can"
    )
    sw.add_argument("--out", help="run directory (default runs/<name>_sil)")
    sw.add_argument("--swarm", default="default")
    sw.add_argument("--api-port-base", type=int, default=14540)
    sw.add_argument("--api-local-base", type=int, default=14580, help="vehicles' API sockets")
    sw.add_argument("--gcs-local-base", type=int, default=18570, help="vehicles' GCS sockets")
    sw.add_argument("--gcs-port", type=int, default=14550)
    sw.add_argument("--zenoh-port-base", type=int, default=7450)
    sw.add_argument("--quiet", action="store_true")
    sw.add_argument("--no-plots", action="store_true", help="skip the PNG plots")
    # Faults: --mavlink-* through a UDP relay per vehicle (both directions), --zenoh-* on every
    # agent's received neighbour states (mavformation/launch/faults.py).
    add_fault_arguments(sw, "mavlink-")
    add_fault_arguments(sw, "zenoh-")
    sw.add_argument("--fault-seed", type=int, default=0, help="seed of the fault draws")
    sw.add_argument(
        "--signing-key",
        metavar="FILE|generate",
        help="sign every vehicle<->agent link; 'generate': a fresh key in <out>/signing.key",
    )
    sw.add_argument(
        "--secure",
        action="store_true",
        help="Zenoh over TLS through a router, one certificate per agent, access control "
        "(each agent may put only its own state; docs/zenoh.md)",
    )
    sw.add_argument(
        "--vehicles-per-process",
        type=positive_int,
        default=1,
        metavar="K",
        help="agents per process: ceil(n/K) agent hosts of K vehicles, one Zenoh session "
        "each (default 1: one process per agent; docs/agent_host.md)",
    )
    sw.add_argument(
        "--host-drive",
        choices=("loop", "threads"),
        default="loop",
        help="with K > 1: one loop serves a host's agents, or one thread per agent",
    )
    # Real autopilots, one per vehicle (docs/real_autopilots.md; launch/autopilots.py)
    sw.add_argument(
        "--vehicles", choices=("sim", "px4-sih", "ardupilot-sitl"), default="sim",
        help="sim: sim-vehicles (default); px4-sih: PX4 SITL with SIH; ardupilot-sitl: "
        "ArduCopter SITL; one autopilot per vehicle, homed at its start, run in a private "
        "network namespace",
    )  # fmt: skip
    sw.add_argument("--px4-bin", metavar="PATH", help="PX4 SITL binary (or MAVFORMATION_PX4_BIN)")
    sw.add_argument(
        "--arducopter-bin", metavar="PATH",
        help="ArduCopter SITL binary (or MAVFORMATION_ARDUCOPTER_BIN)",
    )  # fmt: skip
    sw.add_argument(
        "--ignore-disturbances", action="store_true",
        help="real autopilots: fly without the scenario's disturbances (default: as their "
        "simulated wind, or refused if the wind cannot apply one)",
    )  # fmt: skip
    view_cli.add_view_arguments(sw, recording=True)
    sw.set_defaults(func=_cmd_swarm)
