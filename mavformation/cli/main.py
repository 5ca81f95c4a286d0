"""`mavformation` command line: scenario, report, router (agent and swarm: see their modules)."""

from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path

from mavformation.cli.agent import add_agent_parser
from mavformation.cli.common import EXIT_CONFIG, PROFILES, scenario_overrides
from mavformation.cli.swarm import add_swarm_parser
from mavformation.scenario.load import ConfigError, load_scenario


def _cmd_scenario_run(args: argparse.Namespace) -> int:
    from mavformation.scenario.plot_worker import PlotJob
    from mavformation.view.cli import offline_session

    scenario = load_scenario(args.file, scenario_overrides(args))
    out = Path(args.out) if args.out else Path("runs") / scenario.name
    # The plots' and the recording's processes start before the runner's imports (osqp, scipy,
    # the agent), which they overlap on the second core.
    plot_job = None if args.no_plots else PlotJob.start()
    try:
        view = offline_session(args, scenario, out)  # recording.rrd and/or --view (docs/view.md)
        try:
            from mavformation.scenario.offline import run_scenario, terminal_progress

            result = run_scenario(
                scenario,
                out,
                record_timing=not args.reproducible,
                plots=not args.no_plots,
                progress=None if args.quiet else terminal_progress(scenario.name),
                observe=view.observe,
                after_flight=view.end_input,
                plot_job=plot_job,
            )
        finally:
            view.close()
    except BaseException:
        if plot_job is not None and plot_job.running:
            plot_job.cancel()
        raise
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
    args.skip_teardown = True  # every file is closed and every child has exited: see main()
    return 0


def _cmd_report(args: argparse.Namespace) -> int:
    from mavformation.scenario.report import build_report

    run_dir = Path(args.dir)
    src = run_dir / "scenario.toml"
    if not src.is_file():
        print(f"{src}: missing (every run directory keeps a copy of its scenario)", file=sys.stderr)
        return EXIT_CONFIG
    if (run_dir / "agents").is_dir() and not (run_dir / "telemetry.csv").is_file():
        from mavformation.launch.swarm import merge_telemetry

        rows = merge_telemetry(run_dir / "agents", run_dir / "telemetry.csv")
        print(f"merged {rows} rows from {run_dir / 'agents'}", file=sys.stderr)
    summary = build_report(run_dir, load_scenario(src), plots=not args.no_plots)
    print(json.dumps(summary, indent=2, sort_keys=True))
    return 0


def _cmd_router(args: argparse.Namespace) -> int:
    from mavformation.launch.router import run_router

    return run_router(list(args.listen), args.config)


def _cmd_bench(args: argparse.Namespace) -> int:
    """tools/bench.py of this source checkout (the benchmarks are not part of the package)."""
    import runpy

    script = Path(__file__).resolve().parents[2] / "tools" / "bench.py"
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

    add_agent_parser(sub)
    add_swarm_parser(sub)
    be = sub.add_parser(
        "bench", help="benchmarks (tools/bench.py): MPC step, QP vs CVXPY, offline, Zenoh, SIL"
    )
    be.set_defaults(func=_cmd_bench, bench_args=[])  # main() hands it its flags unparsed
    from mavformation.cli import identify as identify_cli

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
    swp.add_argument(
        "--table-only", action="store_true",
        help="fly nothing: the tables from DIR/results.jsonl as they stand (a stopped sweep's)",
    )  # fmt: skip
    swp.add_argument(
        "--doc", help="also write the tables into this markdown file, between its "
        "'<!-- sweep NAME -->' and '<!-- /sweep NAME -->' lines",
    )  # fmt: skip
    swp.set_defaults(func=_cmd_sweep)
    return p


def _cmd_sweep(args: argparse.Namespace) -> int:
    from mavformation.sweep.run import main as sweep_main

    return sweep_main(args)


def main(argv: list[str] | None = None) -> int:
    """The command line; ``argv`` None: this process's own (the console script, ``python -m``),
    which a finished ``scenario run`` leaves without the interpreter's teardown."""
    own_process = argv is None
    argv = sys.argv[1:] if argv is None else argv
    if argv[:1] == ["bench"]:  # every flag after it is the benchmark's own (tools/bench.py)
        return _cmd_bench(argparse.Namespace(bench_args=argv[1:]))
    args = build_parser().parse_args(argv)
    args.argv = list(argv)  # a command that re-runs itself (swarm in a network namespace)
    try:
        rc: int = args.func(args)
    except ConfigError as err:
        print(f"error: {err}", file=sys.stderr)
        return EXIT_CONFIG
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130
    if own_process and getattr(args, "skip_teardown", False):
        # Freeing numpy's, scipy's and osqp's modules and objects one by one takes longer than
        # the summary; the run's files are closed and its children reaped, so leave at once.
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(rc)
    return rc


if __name__ == "__main__":
    sys.exit(main())
