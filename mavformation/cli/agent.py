"""`mavformation agent`: one vehicle's agent, or several in one process (an agent host)."""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

from mavformation.cli.common import EXIT_CONFIG, PROFILES, scenario_overrides
from mavformation.launch.udp_relay import add_fault_arguments, fault_spec_from_args
from mavformation.scenario.load import load_scenario, require_mavlink_ids
from mavlink_common.url import parse_mavlink_url


def _id_list(flag: str, text: str) -> list[int]:
    try:
        out = [int(x) for x in text.split(",") if x.strip()]
    except ValueError:
        raise ValueError(f"{flag}: a comma-separated list of integers, got {text!r}") from None
    if not out:
        raise ValueError(f"{flag}: empty list")
    return out


def _cmd_agent(args: argparse.Namespace) -> int:
    import logging

    from mavformation.adapters.zenoh.config import ZenohSessionConfig
    from mavformation.agent.options import AgentOptions
    from mavformation.agent.process import instance_port, run_agent

    logging.basicConfig(level=args.log_level, format="%(asctime)s %(name)s %(message)s")
    scenario = load_scenario(args.scenario, scenario_overrides(args), airframes=False)
    require_mavlink_ids(scenario)  # over MAVLink a vehicle id is its system id
    ids = [v.vehicle_id for v in scenario.vehicles]
    try:
        vids = (
            [args.vehicle_id]
            if args.vehicle_ids is None
            else _id_list("--vehicle-ids", args.vehicle_ids)
        )
        if args.api_ports is not None:
            ports = _id_list("--api-ports", args.api_ports)
            if args.api_port is not None:
                raise ValueError("--api-port and --api-ports: give one of them")
        elif args.api_port is not None:
            ports = [args.api_port]
        else:
            ports = []
    except ValueError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return EXIT_CONFIG
    for vid in vids:
        if vid not in ids:
            flag = "--vehicle-id" if args.vehicle_ids is None else "--vehicle-ids"
            print(
                f"error: {args.scenario}: {flag} {vid}: not a vehicle of the "
                f"scenario (vehicles are: {', '.join(map(str, ids))})",
                file=sys.stderr,
            )
            return EXIT_CONFIG
    if len(set(vids)) != len(vids):
        print(f"error: --vehicle-ids: {args.vehicle_ids}: an id given twice", file=sys.stderr)
        return EXIT_CONFIG
    if ports and len(ports) != len(vids):
        print(f"error: --api-ports: {len(ports)} ports for {len(vids)} vehicles", file=sys.stderr)
        return EXIT_CONFIG
    urls: list[str | None] = [None] * len(vids)
    if args.connect is not None:
        given = args.connect.split(",")
        if ports:
            print("error: --connect and --api-port(s): give one of them", file=sys.stderr)
            return EXIT_CONFIG
        if len(given) != len(vids):
            print(f"error: --connect: {len(given)} URLs for {len(vids)} vehicles", file=sys.stderr)
            return EXIT_CONFIG
        for u in given:
            try:
                parse_mavlink_url(u)
            except ValueError as exc:
                print(f"error: --connect: {exc}", file=sys.stderr)
                return EXIT_CONFIG
        urls = list(given)
    configs = list(args.zenoh_config)
    if len(configs) not in (0, 1, len(vids)):
        print(
            f"error: --zenoh-config: give one (a session shared by the agents) or one per "
            f"vehicle ({len(vids)}), got {len(configs)}",
            file=sys.stderr,
        )
        return EXIT_CONFIG
    if args.start_from_stdin and (args.mission_start_s is not None or args.lockstep):
        print("error: --start-from-stdin: not with --mission-start-s or --lockstep (they fix "
              "t = 0 themselves)", file=sys.stderr)  # fmt: skip
        return EXIT_CONFIG
    if args.hover_thrust is not None and not 0.0 < args.hover_thrust < 1.0:
        print(f"error: --hover-thrust: must be in (0, 1), got {args.hover_thrust}", file=sys.stderr)
        return EXIT_CONFIG
    for port in ports:
        if not 1 <= port <= 65535:
            flag = "--api-port" if args.api_ports is None else "--api-ports"
            print(f"error: {flag}: must be a UDP port (1..65535), got {port}", file=sys.stderr)
            return EXIT_CONFIG
    try:
        zenoh_faults = fault_spec_from_args(args, "zenoh-")
    except ValueError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return EXIT_CONFIG
    signing_key = None
    if args.signing_key is not None:
        from mavlink_common.signing_keys import SigningKeyError, load_key

        try:
            signing_key = load_key(args.signing_key)
        except SigningKeyError as exc:
            print(f"error: --signing-key: {exc}", file=sys.stderr)
            return EXIT_CONFIG
    connect_timeout_s = args.connect_timeout_s
    if connect_timeout_s is None:
        connect_timeout_s = 150.0 if args.autopilot == "ardupilot" else 20.0
    for name in ("connect_timeout_s", "clock_wait_s", "max_start_offset_m", "neighbour_wait_s",
                 "world_wait_s"):  # fmt: skip
        v = getattr(args, name) if name != "connect_timeout_s" else connect_timeout_s
        if not (math.isfinite(v) and v > 0.0):
            print(f"error: --{name.replace('_', '-')}: must be > 0, got {v}", file=sys.stderr)
            return EXIT_CONFIG
    agents = []
    for j, vid in enumerate(vids):
        zenoh = ZenohSessionConfig(
            mode=args.zenoh_mode,
            listen=tuple(args.zenoh_listen),
            connect=tuple(args.zenoh_connect),
            config_file=configs[j] if len(configs) > 1 else (configs[0] if configs else None),
        )
        seed = args.fault_seed
        agents.append(
            AgentOptions(
                scenario=scenario,
                vehicle_id=vid,
                api_port=ports[j] if ports else instance_port(ids.index(vid)),
                connect_url=urls[j],
                zenoh=zenoh,
                swarm=args.swarm,
                lockstep=args.lockstep,
                mission_start_s=args.mission_start_s,
                start_from_stdin=args.start_from_stdin,
                clock_wait_s=args.clock_wait_s,
                world_wait_s=args.world_wait_s,
                neighbour_wait_s=args.neighbour_wait_s,
                connect_timeout_s=connect_timeout_s,
                keep_heading=args.heading == "keep",
                ignore_disturbances=args.disturbances == "ignore",
                max_start_offset_m=args.max_start_offset_m,
                out_dir=Path(args.out) if args.out else None,
                end_action=args.end_action,
                autopilot=args.autopilot,
                hover_thrust_norm=args.hover_thrust,
                hover_learning=args.hover_learning,
                exit_with_parent=args.exit_with_parent,
                zenoh_faults=zenoh_faults if zenoh_faults.active else None,
                # hosted agents: the launcher's seed + vehicle index, as one agent per process
                fault_seed=None if seed is None else seed + j,
                signing_key=signing_key,
                view_url=args.view_connect,
                view_recording_id=args.view_recording_id,
            )
        )
    if args.vehicle_ids is None:
        return run_agent(agents[0])
    from mavformation.agent.host import run_host
    from mavformation.agent.options import HostOptions

    return run_host(
        HostOptions(
            agents=tuple(agents),
            shared_session=len(configs) <= 1 or len(vids) == 1,
            drive=args.host_drive,
            exit_with_parent=args.exit_with_parent,
        )
    )


def add_agent_parser(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    ag = sub.add_parser("agent", help="one vehicle's MPC agent (MAVLink + Zenoh), a process")
    ag.add_argument("scenario", help="scenario TOML: controller, formation, this vehicle's rules")
    ag.add_argument(
        "--set", action="append", default=[], metavar="KEY=VALUE",
        help="override a scenario value, e.g. controller.neighbour_prediction=constant_velocity",
    )  # fmt: skip
    ag.add_argument(
        "--profile", choices=PROFILES, metavar="NAME",
        help="fly every vehicle on this profile and model its inner loop in the MPC: "
        "ideal, px4, arducopter (--set items first; docs/vehicle_profiles.md)",
    )  # fmt: skip
    who = ag.add_mutually_exclusive_group(required=True)
    who.add_argument("--vehicle-id", type=int, help="its MAVLink system id")
    who.add_argument(
        "--vehicle-ids",
        metavar="ID,ID,...",
        help="host several agents in this process (docs/agent_host.md), each its own link",
    )
    ag.add_argument("--api-port", type=int, help="UDP port to listen on (default 14540 + index)")
    ag.add_argument("--api-ports", metavar="PORT,...", help="with --vehicle-ids: one per vehicle")
    ag.add_argument(
        "--connect",
        metavar="URL[,URL...]",
        help="the vehicle's link as a connection URL instead of --api-port: udpin://[host]:port, "
        "udpout://host:port, tcp://host:port, serial:///dev/ttyACM0:921600 (one per vehicle "
        "with --vehicle-ids; docs/connections.md)",
    )
    ag.add_argument(
        "--host-drive",
        choices=("loop", "threads"),
        default="loop",
        help="with --vehicle-ids: one loop serves every agent, or one thread per agent",
    )
    ag.add_argument("--swarm", default="default", help="Zenoh key space name")
    ag.add_argument("--zenoh-mode", choices=("peer", "client"), default="peer")
    ag.add_argument("--zenoh-listen", action="append", default=[], help="endpoint, repeatable")
    ag.add_argument("--zenoh-connect", action="append", default=[], help="endpoint, repeatable")
    ag.add_argument(
        "--zenoh-config",
        action="append",
        default=[],
        help="Zenoh JSON5 config file (endpoints, TLS, ...); with --vehicle-ids, once per "
        "vehicle for a session each (per-agent certificates), else one shared session",
    )
    ag.add_argument("--lockstep", action="store_true", help="lockstep (docs/lockstep.md)")
    ag.add_argument(
        "--mission-start-s", type=float, default=None,
        help="expert override: vehicle time of t = 0 (default: t = 0 agreed over Zenoh with "
        "every agent of the scenario, mapped to the vehicle's clock by TIMESYNC; lockstep: 0)",
    )  # fmt: skip
    ag.add_argument(
        "--start-from-stdin", action="store_true",
        help='t = 0 from the launcher: ready once it awaits t = 0, then {"mission_start_s": T} '
        "(vehicle time) on stdin (the swarm launcher's, docs/mission_clock.md)",
    )  # fmt: skip
    ag.add_argument(
        "--clock-wait-s", type=float, default=30.0, help="longest wait for an agreed t = 0 [s]"
    )
    ag.add_argument(
        "--world-wait-s", type=float, default=30.0,
        help='world = "from_vehicle": longest wait for the derived world [s]',
    )  # fmt: skip
    ag.add_argument(
        "--neighbour-wait-s", type=float, default=30.0,
        help="longest wait for the collision rules' neighbours to appear [s]",
    )  # fmt: skip
    ag.add_argument(
        "--disturbances", choices=("refuse", "ignore"), default="refuse",
        help="a scenario disturbance on a real autopilot (not sim-vehicles): refuse the scenario "
        "there (default) or fly without it",
    )  # fmt: skip
    ag.add_argument(
        "--heading", choices=("keep", "scenario"), default="keep",
        help="real time: fly at the vehicle's own heading (keep; a scenario that sets "
        "controller.heading_enu_rad gets that) or always the scenario's",
    )  # fmt: skip
    ag.add_argument(
        "--connect-timeout-s", type=float, default=None,
        help="longest handshake [s] (default 20; with --autopilot ardupilot 150: its EKF origin "
        "comes ~20-45 s and LOCAL_POSITION_NED ~42 s after boot)",
    )  # fmt: skip
    ag.add_argument(
        "--max-start-offset-m", type=float, default=1.0,
        help="refuse to start a vehicle farther than this from its start_enu_m [m]",
    )  # fmt: skip
    ag.add_argument("--out", help="directory for agent_<id>.csv")
    ag.add_argument("--end-action", choices=("hold", "land"), default="hold")
    ag.add_argument(
        "--autopilot",
        choices=("auto", "px4", "ardupilot"),
        default="auto",
        help="offboard path: from HEARTBEAT.autopilot (auto), PX4 OFFBOARD or ArduPilot GUIDED",
    )
    ag.add_argument(
        "--hover-learning", choices=("measure", "fly"), default="measure",
        help="ArduPilot: the hover thrust learned in flight is checked against MOT_THST_HOVER "
        "(measure) or also flown (fly) (docs/agent_mavlink.md)",
    )  # fmt: skip
    ag.add_argument(
        "--hover-thrust",
        type=float,
        help="normalized hover thrust (0, 1) for autopilots without MPC_THR_HOVER/MOT_THST_HOVER",
    )
    ag.add_argument("--log-level", default="WARNING")
    ag.add_argument(
        "--exit-with-parent", action="store_true", help="stop when the launching process dies"
    )
    add_fault_arguments(ag, "zenoh-")  # faults on received neighbour states (docs: faults.py)
    ag.add_argument("--fault-seed", type=int, default=None, help="seed of the fault draws")
    ag.add_argument(
        "--signing-key",
        metavar="FILE",
        help="MAVLink 2 signing key (64 hex digits or 32 bytes, mode 0600): sign all sent, "
        "drop unsigned vehicle frames",
    )
    ag.add_argument(
        "--view-connect",
        metavar="URL",
        help="stream to a rerun viewer, rerun+http://127.0.0.1:9876/proxy (docs/view.md)",
    )
    ag.add_argument(
        "--view-recording-id",
        default="mavformation",
        help="the recording the agents of one swarm share",
    )
    ag.set_defaults(func=_cmd_agent)
