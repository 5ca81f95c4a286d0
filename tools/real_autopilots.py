"""Figures on real autopilots (issue 10): PX4 SITL (SIH) and ArduCopter SITL beside our profiles.

    MAVFORMATION_PX4_BIN=.../build/px4_sitl_default/bin/px4 \\
    MAVFORMATION_ARDUCOPTER_BIN=.../build/sitl/bin/arducopter \\
        .venv/bin/python tools/real_autopilots.py measure --autopilot px4 --out runs/px4_inner.json
        .venv/bin/python tools/real_autopilots.py table --out docs/real_autopilots.md

Everything runs inside a private loopback-only network namespace made by this script (``unshare
-n``; both autopilots bind 0.0.0.0). Every process it starts is stopped in a ``finally``.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from tools.real_autopilots_procs import (  # noqa: E402
    ARDUCOPTER_ENV,
    PX4_ENV,
    TRUTH_PORT_BASE,
    Autopilots,
    binary,
    ensure_netns,
)

FIG8 = REPO / "tools" / "scenarios" / "paper_fig8.toml"


def _bin_or_exit(kind: str) -> Path:
    env = PX4_ENV if kind == "px4" else ARDUCOPTER_ENV
    b = binary(env)
    if b is None:
        raise SystemExit(
            f"error: {env} must name the {kind} SITL binary (see /work/shared/SITL.md)"
        )
    return b


def cmd_measure(args: argparse.Namespace) -> int:
    from mavformation.adapters.mavlink.link import MavlinkVehicleLink
    from mavformation.agent.identify import IdentifyConfig
    from mavformation.scenario.load import load_scenario
    from tools.real_autopilots_measure import (
        MSG_ATTITUDE,
        MSG_HIL_STATE_QUATERNION,
        TruthRecorder,
        link_config,
        measure,
    )

    kind = args.autopilot
    bin_path = _bin_or_exit(kind)
    sc = load_scenario(FIG8, [])
    c = sc.controller
    with tempfile.TemporaryDirectory(prefix=f"real_{kind}_") as tmp:
        aps = Autopilots(Path(tmp))
        recorder = None
        try:
            msg = MSG_HIL_STATE_QUATERNION if kind == "px4" else MSG_ATTITUDE
            recorder = TruthRecorder(TRUTH_PORT_BASE, msg, 100.0 if kind == "px4" else 50.0)
            with MavlinkVehicleLink(link_config(kind, sc.world, c.mass_kg, c.g_m_s2)) as link:
                if kind == "px4":
                    aps.px4(bin_path, 0, sc.world)
                else:
                    aps.arducopter(bin_path, 0, 1, sc.world)
                cfg = IdentifyConfig(tilt_step_deg=args.tilt_deg, step_s=args.step_s,
                                     repeats=args.repeats, ts_s=c.ts_s)  # fmt: skip
                out = measure(link, recorder, kind, c.mass_kg, c.g_m_s2, sc.world.alt_m, cfg)
        finally:
            if recorder is not None:
                recorder.close()
            aps.stop_all()
            if args.keep_logs:
                for p in aps.procs:
                    dst = Path(args.keep_logs) / p.log.name
                    dst.parent.mkdir(parents=True, exist_ok=True)
                    dst.write_text(p.text())
    text = json.dumps(out, indent=1)
    print(text)
    if args.out:
        Path(args.out).parent.mkdir(parents=True, exist_ok=True)
        Path(args.out).write_text(text + "\n")
    return 0


FIG10 = REPO / "tools" / "scenarios" / "paper_fig10.toml"
PX4_MISSION_START_S = 40.0  # PX4 boot clock: ~6 s to ready, the agent's takeoff, margin


def _settings(scenario: Path) -> str:
    import dataclasses
    import subprocess

    from mavformation.scenario.load import load_scenario

    c = dataclasses.asdict(load_scenario(scenario, []).controller)
    keys = [k for k in c if k.startswith(("inner_loop", "rho", "eta", "delta_u", "solver",
                                          "phi_max", "horizon_n", "control_horizon",
                                          "velocity_from", "disturbance_observer"))]  # fmt: skip
    head = subprocess.run(["git", "-C", str(REPO), "rev-parse", "--short", "HEAD"],
                          capture_output=True, text=True).stdout.strip()  # fmt: skip
    return f"commit {head}; [controller] " + ", ".join(f"{k} = {c[k]}" for k in keys)


def cmd_table(args: argparse.Namespace) -> int:
    from mavformation.scenario.load import load_scenario
    from tools import real_autopilots_cases as cases
    from tools.real_autopilots_render import inner_loops, render

    runs = Path(args.runs)
    runs.mkdir(parents=True, exist_ok=True)
    sets = tuple(args.set)

    def mpc(kind: str) -> tuple[str, ...]:
        """``--lag-aware``: the MPC preset of the vehicle kind (``--profile``'s controller
        items), then ``--set`` (which wins)."""
        if not args.lag_aware or kind == "ideal":
            return sets
        from mavformation.scenario.load import profile_overrides

        return (*(i for i in profile_overrides(kind) if i.startswith("controller.")), *sets)

    inner = inner_loops(args.inner_loop)
    if args.from_results:
        merged: dict[str, dict[str, object]] = {"fig8": {}, "fig10": {}, "truth": {}}
        settings_seen: list[str] = []
        bins_seen: dict[str, str | None] = {"px4": None, "arducopter": None}
        for f in args.from_results:  # later files add or replace rows
            saved = json.loads(Path(f).read_text())
            for case, rows in saved["results"].items():
                merged.setdefault(case, {}).update(rows)
            run = Path(f).parent / "fig8_px4sih"
            settle_s = load_scenario(FIG8, []).settle_time_s
            if (run / "truth_1.json").exists() and not saved["results"].get("truth"):
                merged["truth"]["PX4 SIH"] = _truth(run, settle_s)  # from the raw recording
            if saved["settings"] not in settings_seen:
                settings_seen.append(saved["settings"])
            bins_seen.update({k: v for k, v in saved["bins"].items() if v})
        text = render(merged, "; and ".join(settings_seen), bins_seen, inner)
        Path(args.out).write_text(text)
        print(text)
        return 0
    px4, ac = binary(PX4_ENV), binary(ARDUCOPTER_ENV)
    results: dict[str, dict[str, object]] = {"fig8": {}, "fig10": {}, "truth": {}}
    settle = load_scenario(FIG8, []).settle_time_s
    air = cases.cut_scenario(FIG8, runs / "fig8_slot1_air.toml", [1], "air", None,
                             mpc("arducopter"))  # fmt: skip
    settings = _settings(air)
    if args.lag_aware:  # one MPC per vehicle kind
        settings = "; ".join(
            f"{kind} MPC: " + _settings(cases.cut_scenario(
                FIG8, runs / f"settings_{kind}.toml", [1], "air", None, mpc(kind)))
            for kind in ("ideal", "px4", "arducopter")
        )  # fmt: skip

    def record(case: str, name: str, fn: object) -> None:
        name += args.label
        load0 = os.getloadavg()[0]
        try:
            results[case][name] = fn()  # type: ignore[operator]
            row = results[case][name]
            if isinstance(row, dict):
                row["load_1min"] = round((load0 + os.getloadavg()[0]) / 2, 1)
        except Exception as exc:  # a failed flight is a row that says why
            results[case][name] = {"error": f"{type(exc).__name__}: {exc}"}
        print(name, case, results[case][name], flush=True)

    if "fig8" in args.only:
        for prof in cases.profiles_available():
            sc = cases.cut_scenario(FIG8, runs / f"fig8_{prof}.toml", [1], "air",
                                    None if prof == "ideal" else prof, mpc(prof))  # fmt: skip

            def sim(sc: Path = sc, prof: str = prof) -> object:
                tel = cases.read_telemetry(cases.fly_offline(sc, runs / f"fig8_{prof}", []))[1]
                return cases.slot_metrics(tel, settle)

            record("fig8", f"our `{prof}` (offline)", sim)
        if px4 is not None and not args.skip_px4:
            ground = cases.cut_scenario(FIG8, runs / "fig8_px4sih.toml", [1], "ground", None,
                                        mpc("px4"))  # fmt: skip

            def sih() -> object:
                out = cases.fly_px4(px4, ground, runs / "fig8_px4sih", PX4_MISSION_START_S,
                                   args.truth)  # fmt: skip
                if args.truth:
                    results["truth"]["PX4 SIH"] = _truth(runs / "fig8_px4sih", settle)
                tel = cases.read_telemetry(out)[1]
                return cases.slot_metrics(tel, settle)

            record("fig8", "PX4 SIH", sih)
        if ac is not None and not args.skip_arducopter:

            def apc() -> object:
                tel = cases.read_telemetry(cases.fly_arducopter(ac, air, runs / "fig8_arducopter"))[
                    1
                ]
                return cases.slot_metrics(tel, settle)

            record("fig8", "ArduCopter SITL", apc)
    if "fig10" in args.only:
        f10 = load_scenario(FIG10, [])
        rule_from = min(c.active_from_s for v in f10.vehicles for c in v.collision)
        for prof in cases.profiles_available():
            sc = cases.cut_scenario(FIG10, runs / f"fig10_{prof}.toml", [1, 2, 3], "air",
                                    None if prof == "ideal" else prof, mpc(prof))  # fmt: skip

            def sim10(sc: Path = sc, prof: str = prof) -> object:
                out = cases.fly_offline(sc, runs / f"fig10_{prof}", [])
                return cases.fig10_metrics(cases.read_telemetry(out), rule_from)

            record("fig10", f"our `{prof}` (offline)", sim10)
        if px4 is not None and not args.skip_px4:
            g10 = cases.cut_scenario(
                FIG10, runs / "fig10_px4sih.toml", [1, 2, 3], "ground", None, mpc("px4")
            )

            def sih10() -> object:
                out = cases.fly_px4(px4, g10, runs / "fig10_px4sih", PX4_MISSION_START_S)
                return cases.fig10_metrics(cases.read_telemetry(out), rule_from)

            record("fig10", "PX4 SIH", sih10)
    bins = {"px4": str(px4) if px4 else None, "arducopter": str(ac) if ac else None}
    saved = {"results": results, "settings": settings, "bins": bins}
    (runs / "results.json").write_text(json.dumps(saved, indent=1, default=float) + "\n")
    text = render(results, settings, bins, inner)
    Path(args.out).write_text(text)
    print(text)
    return 0


def _truth(run: Path, settle_s: float) -> dict[str, object]:
    """EKF2 against SIH's truth after the settle time (real_autopilots_truth.analyse)."""
    from tools.real_autopilots_truth import analyse

    home = json.loads((run / "homes.json").read_text())["1"]
    t0_ms = (PX4_MISSION_START_S + settle_s) * 1e3
    out = analyse(run / "truth_1.json", tuple(home), t0_ms, t0_ms + 1e5)
    return {k: v for k, v in out.items() if k != "thrust_sp"}


def cmd_ekf(args: argparse.Namespace) -> int:
    from tools.real_autopilots_ekf import main as ekf_main
    from tools.real_autopilots_render import shown_args

    return ekf_main(args.dirs, args.out, args.json, " ".join(shown_args()))


def cmd_compare(args: argparse.Namespace) -> int:
    from tools.real_autopilots_compare import main as compare_main
    from tools.real_autopilots_render import shown_args

    runs = Path(args.runs)
    runs.mkdir(parents=True, exist_ok=True)
    return compare_main(args.flights, runs, args.out, " ".join(shown_args()))


def cmd_sway(args: argparse.Namespace) -> int:
    from tools.real_autopilots_render import shown_args
    from tools.real_autopilots_sway import main as sway_main

    return sway_main(args.flights, args.out, args.json, " ".join(shown_args()))


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    sub = p.add_subparsers(dest="cmd", required=True)
    m = sub.add_parser("measure", help="identify one autopilot's inner loop, with ground truth")
    m.add_argument("--autopilot", choices=("px4", "arducopter"), required=True)
    m.add_argument("--out", help="JSON file for the results")
    m.add_argument("--tilt-deg", type=float, default=3.0)
    m.add_argument("--step-s", type=float, default=1.0)
    m.add_argument("--repeats", type=int, default=2)
    m.add_argument("--keep-logs", metavar="DIR", help="copy the autopilot's console log here")
    m.set_defaults(func=cmd_measure)
    t = sub.add_parser("table", help="fly every case and write docs/real_autopilots.md")
    t.add_argument("--out", default=str(REPO / "docs" / "real_autopilots.md"))
    t.add_argument("--runs", default=str(REPO / "runs" / "real_autopilots"))
    t.add_argument("--only", nargs="+", choices=("fig8", "fig10"), default=["fig8", "fig10"])
    t.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="applied to every flight's scenario, e.g. controller.inner_loop='\"px4\"'",
    )
    t.add_argument(
        "--inner-loop",
        action="append",
        default=[],
        metavar="NAME=FILE.json",
        help="add the fits of a `measure` output to the document",
    )
    t.add_argument(
        "--from-results",
        metavar="RESULTS.json",
        nargs="+",
        help="render previous runs' RUNS/results.json (rows merged) instead of flying",
    )
    t.add_argument("--skip-px4", action="store_true")
    t.add_argument(
        "--lag-aware",
        action="store_true",
        help="fly each vehicle kind with its MPC preset (as --profile: px4 on our px4 profile "
        "and PX4 SIH, arducopter on ours and ArduCopter SITL; ideal keeps the paper's MPC)",
    )
    t.add_argument(
        "--truth",
        action="store_true",
        help="PX4 SIH fig8: record SIH's truth beside the estimate (truth_<id>.json)",
    )
    t.add_argument("--skip-arducopter", action="store_true")
    t.add_argument("--label", default="", help="appended to every row's name (a variant's rows "
                   "beside the earlier ones, merged with --from-results)")  # fmt: skip
    t.set_defaults(func=cmd_table)
    from tools import real_autopilots_swarm as swarm_fig

    w = sub.add_parser("swarm", help="Fig 10 as `mavformation swarm` per vehicle kind")
    w.add_argument("--out", default=str(REPO / "docs" / "real_autopilots_swarm.md"))
    w.add_argument("--json", help="raw results (default: --out with .json)")
    w.add_argument("--runs", default=str(REPO / "runs" / "real_autopilots_swarm"))
    w.add_argument("--only", nargs="+", choices=[c[1] for c in swarm_fig.CASES])
    w.add_argument("--scenario", default=str(swarm_fig.FIG10),
                   help="the Fig 10 scenario file flown (default paper_fig10.toml; vehicle 2 "
                   "pushed, D between 1 and 2)")  # fmt: skip
    w.add_argument("--from-json", metavar="JSON", nargs="+",
                   help="render saved results, FILE[:SLUG,...] (merged), fly nothing")  # fmt: skip
    w.set_defaults(func=swarm_fig.main)
    e = sub.add_parser("ekf", help="EKF2's tilt error in PX4 SIH flights' logs (px4 profile)")
    e.add_argument("dirs", nargs="+", metavar="RUN_DIR", help="searched for *.ulg")
    e.add_argument("--out", help="markdown (docs/real_autopilots_ekf.md)")
    e.add_argument("--json", help="per-flight results")
    e.set_defaults(func=cmd_ekf)
    c = sub.add_parser("compare", help="PX4 SIH flights beside their px4-profile offline twins")
    c.add_argument(
        "flights", nargs="+", metavar="NAME=RUN_DIR=SCENARIO.toml[=PROFILE]",
        help="a flight's run directory and the scenario it flew; PROFILE of its twin: px4 "
        "(default) or arducopter (for an ArduCopter SITL flight)",
    )  # fmt: skip
    c.add_argument("--runs", default=str(REPO / "runs" / "real_autopilots_compare"))
    c.add_argument("--out", help="markdown (docs/real_autopilots_compare.md)")
    c.set_defaults(func=cmd_compare)
    s = sub.add_parser("sway", help="PX4 SIH fig8-slot sway against EKF2's errors, by band")
    s.add_argument("flights", nargs="+", metavar="NAME=RUN_DIR", help="a `table` run directory")
    s.add_argument("--out", help="markdown (docs/real_autopilots_sway.md)")
    s.add_argument("--json", help="per-flight results")
    s.set_defaults(func=cmd_sway)
    args = p.parse_args(argv)
    ensure_netns([sys.executable, str(Path(__file__).resolve()), *(argv or sys.argv[1:])])
    rc: int = args.func(args)
    return rc


if __name__ == "__main__":
    sys.exit(main())
