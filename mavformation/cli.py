"""`mavformation` command line: scenario, report, router (agent and swarm: see their modules)."""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import sys
from pathlib import Path

from mavformation.config import ConfigError, load_scenario, profile_overrides
from mavformation.udp_relay import add_fault_arguments, fault_spec_from_args
from mavlink_common.url import parse_mavlink_url

EXIT_CONFIG = 2


PROFILES = ("ideal", "px4", "arducopter")


def _overrides(args: argparse.Namespace) -> list[str]:
    """``--profile``'s --set items, then the command line's own (which win)."""
    items = list(profile_overrides(args.profile)) if getattr(args, "profile", None) else []
    return items + list(args.set)


def _cmd_scenario_run(args: argparse.Namespace) -> int:
    from mavformation.scenario import run_scenario, terminal_progress
    from mavformation.view.cli import offline_session

    scenario = load_scenario(args.file, _overrides(args))
    out = Path(args.out) if args.out else Path("runs") / scenario.name
    view = offline_session(args, scenario, out)  # recording.rrd and/or --view (docs/view.md)
    try:
        result = run_scenario(
            scenario,
            out,
            record_timing=not args.reproducible,
            plots=not args.no_plots,
            progress=None if args.quiet else terminal_progress(scenario.name),
            observe=view.observe,
        )
    finally:
        view.close()
    s = result.summary
    print(f"run directory: {out}")
    print(f"  min separation (m): {json.dumps(s['min_separation_m'])}")
    print(
        f"  max tracking error after {scenario.settle_time_s} s (m): "
        f"{json.dumps(s['max_tracking_error_m'])}"
    )
    print(f"  QP solve (us): {json.dumps(s['qp_solve_us'])}, failures: {s['qp_failures']}")
    if not args.no_plots:
        print(f"  plots: {out}/trajectories_xy.png, separation.png, position_time.png")
    return 0


def _cmd_report(args: argparse.Namespace) -> int:
    from mavformation.report import build_report

    run_dir = Path(args.dir)
    src = run_dir / "scenario.toml"
    if not src.is_file():
        print(f"{src}: missing (every run directory keeps a copy of its scenario)", file=sys.stderr)
        return EXIT_CONFIG
    if (run_dir / "agents").is_dir() and not (run_dir / "telemetry.csv").is_file():
        from mavformation.swarm import merge_telemetry

        rows = merge_telemetry(run_dir / "agents", run_dir / "telemetry.csv")
        print(f"merged {rows} rows from {run_dir / 'agents'}", file=sys.stderr)
    summary = build_report(run_dir, load_scenario(src), plots=not args.no_plots)
    print(json.dumps(summary, indent=2, sort_keys=True))
    return 0


def _cmd_router(args: argparse.Namespace) -> int:
    from mavformation.router import run_router

    return run_router(list(args.listen), args.config)


def _cmd_bench(args: argparse.Namespace) -> int:
    """tools/bench.py of this source checkout (the benchmarks are not part of the package)."""
    import runpy

    script = Path(__file__).resolve().parents[1] / "tools" / "bench.py"
    if not script.is_file():
        print(f"error: {script}: not found (benchmarks need a source checkout)", file=sys.stderr)
        return EXIT_CONFIG
    argv, sys.argv = sys.argv, [str(script), *args.bench_args]
    try:
        runpy.run_path(str(script), run_name="__main__")
    except SystemExit as exc:
        return int(exc.code or 0)
    finally:
        sys.argv = argv
    return 0


def _positive_int(text: str) -> int:
    try:
        k = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"an integer >= 1, got {text!r}") from None
    if k < 1:
        raise argparse.ArgumentTypeError(f"an integer >= 1, got {k}")
    return k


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

    from mavformation.adapters.zenoh_config import ZenohSessionConfig
    from mavformation.agent_process import AgentOptions, instance_port, run_agent

    logging.basicConfig(level=args.log_level, format="%(asctime)s %(name)s %(message)s")
    scenario = load_scenario(args.scenario, _overrides(args))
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
        from mavformation.signing_keys import SigningKeyError, load_key

        try:
            signing_key = load_key(args.signing_key)
        except SigningKeyError as exc:
            print(f"error: --signing-key: {exc}", file=sys.stderr)
            return EXIT_CONFIG
    connect_timeout_s = args.connect_timeout_s
    if connect_timeout_s is None:
        connect_timeout_s = 150.0 if args.autopilot == "ardupilot" else 20.0
    for name in ("connect_timeout_s", "clock_wait_s", "max_start_offset_m"):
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
                clock_wait_s=args.clock_wait_s,
                connect_timeout_s=connect_timeout_s,
                keep_heading=args.heading == "keep",
                ignore_disturbances=args.disturbances == "ignore",
                max_start_offset_m=args.max_start_offset_m,
                out_dir=Path(args.out) if args.out else None,
                end_action=args.end_action,
                autopilot=args.autopilot,
                hover_thrust_norm=args.hover_thrust,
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
    from mavformation.agent_host import HostOptions, run_host

    return run_host(
        HostOptions(
            agents=tuple(agents),
            shared_session=len(configs) <= 1 or len(vids) == 1,
            drive=args.host_drive,
            exit_with_parent=args.exit_with_parent,
        )
    )


def _cmd_swarm(args: argparse.Namespace) -> int:
    from mavformation.swarm import SwarmOptions, run_swarm
    from mavformation.view.cli import swarm_view

    scenario = load_scenario(args.scenario, _overrides(args))
    out = Path(args.out) if args.out else Path("runs") / (scenario.name + "_sil")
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
    )
    view_args, close_view = swarm_view(args, scenario)  # --view (docs/view.md)
    try:
        return run_swarm(scenario, dataclasses.replace(opts, extra_agent_args=view_args))
    finally:
        close_view()


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="mavformation",
        description="Decentralized MPC formation flight (Viana et al., ICUAS 2015) over MAVLink.",
    )
    sub = p.add_subparsers(dest="command", required=True)

    sc = sub.add_parser("scenario", help="offline scenarios (in memory, simulated clock)")
    scs = sc.add_subparsers(dest="scenario_command", required=True)
    run = scs.add_parser("run", help="run a scenario file offline and write a run directory")
    run.add_argument("file", help="scenario TOML (format: docs/scenarios.md)")
    run.add_argument(
        "--set", action="append", default=[], metavar="KEY=VALUE",
        help="override a scenario value, e.g. controller.neighbour_prediction=constant_velocity",
    )  # fmt: skip
    run.add_argument(
        "--profile", choices=PROFILES, metavar="NAME",
        help="fly every vehicle on this profile and model its inner loop in the MPC: "
        "ideal, px4, arducopter (--set items first; docs/vehicle_profiles.md)",
    )  # fmt: skip
    run.add_argument("--out", help="run directory (default runs/<name>)")
    run.add_argument("--no-plots", action="store_true", help="skip the PNG plots")
    run.add_argument(
        "--reproducible",
        action="store_true",
        help="leave wall-clock solve times out, so the same file gives the same bytes",
    )
    run.add_argument("--quiet", action="store_true", help="no progress bar")
    from mavformation.view import cli as view_cli

    view_cli.add_view_arguments(run, recording=True)
    run.set_defaults(func=_cmd_scenario_run)

    rep = sub.add_parser("report", help="rebuild summary.json and plots from DIR/telemetry.csv")
    rep.add_argument("dir")
    rep.add_argument("--no-plots", action="store_true")
    rep.set_defaults(func=_cmd_report)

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
        "--clock-wait-s", type=float, default=30.0, help="longest wait for an agreed t = 0 [s]"
    )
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
    # Faults: --mavlink-* through a UDP relay per vehicle (both directions), --zenoh-* on every
    # agent's received neighbour states (mavformation/faults.py).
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
        type=_positive_int,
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
    view_cli.add_view_arguments(sw, recording=False)
    sw.set_defaults(func=_cmd_swarm)

    be = sub.add_parser(
        "bench", help="benchmarks (tools/bench.py): MPC step, QP vs CVXPY, offline, Zenoh, SIL"
    )
    be.set_defaults(func=_cmd_bench, bench_args=[])  # main() hands it its flags unparsed
    from mavformation import identify_cli

    idf = sub.add_parser("identify", help="measure a vehicle's inner loop (lag, delay per axis)")
    identify_cli.add_arguments(idf)
    idf.set_defaults(func=identify_cli.run_cli)
    rt = sub.add_parser("router", help="run a Zenoh router from this package (no extra binary)")
    rt.add_argument(
        "--listen", action="append", default=[], help="endpoint, e.g. tcp/127.0.0.1:7447"
    )
    rt.add_argument("--config", help="a Zenoh JSON5 config file")
    rt.set_defaults(func=_cmd_router)
    vw = sub.add_parser("view", help="replay a run directory in a rerun viewer (docs/view.md)")
    view_cli.add_arguments(vw)
    vw.set_defaults(func=view_cli.run_cli)
    swp = sub.add_parser("sweep", help="fly many scenarios offline and tabulate (docs/sweeps.md)")
    swp.add_argument("spec", help="a sweep spec (TOML), e.g. tools/sweeps/random_1000.toml")
    swp.add_argument("--out", required=True, help="its directory (a sweep resumes in it)")
    swp.add_argument("--scheduler", help="an existing Dask scheduler, tcp://HOST:8786")
    swp.add_argument("--workers", type=int, help="local worker processes (default: every core)")
    swp.add_argument("--limit", type=int, help="only the first N cases")
    swp.add_argument("--keep-runs", action="store_true", help="keep each case's run directory")
    swp.add_argument("--no-plots", action="store_true")
    swp.set_defaults(func=_cmd_sweep)
    return p


def _cmd_sweep(args: argparse.Namespace) -> int:
    from mavformation.sweep.run import main as sweep_main

    return sweep_main(args)


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if argv[:1] == ["bench"]:  # every flag after it is the benchmark's own (tools/bench.py)
        return _cmd_bench(argparse.Namespace(bench_args=argv[1:]))
    args = build_parser().parse_args(argv)
    try:
        rc: int = args.func(args)
    except ConfigError as err:
        print(f"error: {err}", file=sys.stderr)
        return EXIT_CONFIG
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130
    return rc


if __name__ == "__main__":
    sys.exit(main())
