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


SLOT_ROWS = ("tilt_mean_deg", "sway_pp_m", "max_error_m", "rescued_share", "qp_p50_ms")
SLOT_HEAD = ("commanded tilt mean [deg]", "sway p-p [m]", "max error [m]", "rescued QPs",
             "QP p50 [ms]")  # fmt: skip
TARGET = {"tilt_mean_deg": "< 2", "sway_pp_m": "< 0.05", "max_error_m": "<= 0.08",
          "rescued_share": "< 5 %", "qp_p50_ms": "< 0.3"}  # fmt: skip
FIG10 = REPO / "tools" / "scenarios" / "paper_fig10.toml"
NOTES = (
    "- PX4 SIH: one `px4 -i i` per vehicle (SYS_AUTOSTART 10040, home = the world reference "
    "moved to the vehicle's start), ground start: the agent arms and takes off with NAV_TAKEOFF, "
    "t = 0 at 40 s of each PX4's own boot clock (instances started together; their clocks "
    "differ by the spread of their starts, about a second).",
    "- Fig 10's push on PX4 SIH is SIH wind: SIH_WIND_N/E = -F_N/E / SIH_KDV (SIH's wind blows "
    "*from* north/east; drag 1 N/(m/s) on the 1 kg quad), set over MAVLink on the vehicle's own "
    "mission clock, from the step's start to its end.",
    "- ArduCopter SITL (GUIDED_NOGPS, GUID_OPTIONS bit 3: thrust as thrust): the fig8 slot's "
    "script takes it off in GUIDED with NAV_TAKEOFF (2.5 m above home) and the agent starts "
    "from that hover (air start).",
    "- Fig 10 on three PX4 SIH and three ArduCopter SITL as one `mavformation swarm --vehicles "
    "...` command each (ground start by the agents, SIH_WIND / SIM_WIND pushes), beside our "
    "profiles flown the same way: [real_autopilots_swarm.md](real_autopilots_swarm.md) "
    "(`tools/real_autopilots.py swarm`).",
    "- Timing of SIH's truth: PX4 leaves HIL_STATE_QUATERNION.time_usec at 0, so its samples "
    "are timed by arrival, mapped to PX4's clock by the median (arrival - time_boot_ms) of the "
    "ATTITUDE messages of the same link. Where that mapping spreads (the row above the "
    "`attitude` fits), the delays of `attitude` and `true_velocity` move with it; their lags "
    "and drags do not. `attitude_estimate` (PX4's ATTITUDE, its own time stamps, no mapping) is "
    "the reference for roll/pitch delays; the thrust path has no time-stamped truth.",
    "- `agent_view` is what the MPC sees (EKF2's LOCAL_POSITION_NED velocity); where its fit is "
    "refused, `mavformation identify` refuses to print values for that vehicle.",
)
PX4_MISSION_START_S = 40.0  # PX4 boot clock: ~6 s to ready, the agent's takeoff, margin


def _fmt(k: str, v: float) -> str:
    if v != v:  # NaN
        return "-"
    return f"{100 * v:.1f} %" if k == "rescued_share" else f"{v:.3f}"


def _settings(scenario: Path) -> str:
    import dataclasses
    import subprocess

    from mavformation.scenario.load import load_scenario

    c = dataclasses.asdict(load_scenario(scenario, []).controller)
    keys = [k for k in c if k.startswith(("inner_loop", "rho", "eta", "delta_u", "solver",
                                          "phi_max", "horizon_n", "control_horizon",
                                          "velocity_from"))]  # fmt: skip
    head = subprocess.run(["git", "-C", str(REPO), "rev-parse", "--short", "HEAD"],
                          capture_output=True, text=True).stdout.strip()  # fmt: skip
    return f"commit {head}; [controller] " + ", ".join(f"{k} = {c[k]}" for k in keys)


def cmd_table(args: argparse.Namespace) -> int:
    from mavformation.scenario.load import load_scenario
    from tools import real_autopilots_cases as cases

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

    inner = _inner_loops(args.inner_loop)
    if args.from_results:
        merged: dict[str, dict[str, object]] = {"fig8": {}, "fig10": {}, "rms": {}, "truth": {}}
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
            prof = Path(f).parent / "fig8_px4" / "telemetry.csv"
            rms = merged["rms"].get("px4 profile vs PX4 SIH")
            if isinstance(rms, dict) and "rms_sih_m" not in rms and prof.exists():
                a = cases.read_telemetry(prof)[1]  # from the runs' own telemetry
                b = cases.read_telemetry(run / "telemetry.csv")[1]
                rms["rms_profile_m"] = cases.rms_error(a, settle_s)
                rms["rms_sih_m"] = cases.rms_error(b, settle_s)
            if saved["settings"] not in settings_seen:
                settings_seen.append(saved["settings"])
            bins_seen.update({k: v for k, v in saved["bins"].items() if v})
        text = render(merged, "; and ".join(settings_seen), bins_seen, inner)
        Path(args.out).write_text(text)
        print(text)
        return 0
    px4, ac = binary(PX4_ENV), binary(ARDUCOPTER_ENV)
    results: dict[str, dict[str, object]] = {"fig8": {}, "fig10": {}, "rms": {}, "truth": {}}
    traces: dict[str, dict[str, object]] = {}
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
                traces[f"sim-vehicles {prof}"] = tel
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
                traces["PX4 SIH"] = tel
                return cases.slot_metrics(tel, settle)

            record("fig8", "PX4 SIH", sih)
        if ac is not None and not args.skip_arducopter:

            def apc() -> object:
                tel = cases.read_telemetry(cases.fly_arducopter(ac, air, runs / "fig8_arducopter"))[
                    1
                ]
                return cases.slot_metrics(tel, settle)

            record("fig8", "ArduCopter SITL", apc)
        if "PX4 SIH" in traces and "sim-vehicles px4" in traces:
            a, b = traces["sim-vehicles px4"], traces["PX4 SIH"]
            rms = cases.rms_difference(a, b, settle)  # type: ignore[arg-type]
            results["rms"]["px4 profile vs PX4 SIH"] = {
                "rms_m": rms,
                "rms_profile_m": cases.rms_error(a, settle),  # type: ignore[arg-type]
                "rms_sih_m": cases.rms_error(b, settle),  # type: ignore[arg-type]
            }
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


def _drag_floor() -> str:
    """The commanded tilt that fig8's slot costs on SIH's drag alone (no sway at all)."""
    import math

    from mavformation.scenario.load import load_scenario
    from tools.real_autopilots_cases import SIH_KDV_N_S_M

    sc = load_scenario(FIG8, [])
    v = sc.formation.trajectory.speed_m_s
    a = SIH_KDV_N_S_M / 1.0 * v  # the 1 kg SIH quad
    tilt = math.degrees(math.atan(a / sc.controller.g_m_s2))
    return (f"- Tilt floor on PX4 SIH: fig8's slot flies at {v:g} m/s, and SIH's linear drag "
            f"(SIH_KDV {SIH_KDV_N_S_M:g} N/(m/s), 1 kg) costs {a:g} m/s^2 to hold it: a commanded "
            f"tilt of atan({a:g} / g) = {tilt:.2f} deg with no sway at all, above the < 2 deg "
            "target (which assumes a drag-free vehicle).")  # fmt: skip


def _truth(run: Path, settle_s: float) -> dict[str, object]:
    """EKF2 against SIH's truth after the settle time (real_autopilots_truth.analyse)."""
    from tools.real_autopilots_truth import analyse

    home = json.loads((run / "homes.json").read_text())["1"]
    t0_ms = (PX4_MISSION_START_S + settle_s) * 1e3
    out = analyse(run / "truth_1.json", tuple(home), t0_ms, t0_ms + 1e5)
    return {k: v for k, v in out.items() if k != "thrust_sp"}


TRUTH_ROWS = (
    ("vel", "reported velocity - true velocity [m/s]"),
    ("posrate", "reported position's rate over its interval - true velocity [m/s]"),
    ("pos", "reported position - true position [m]"),
    ("tilt_acc", "EKF2 tilt - true tilt, as g tan [m/s^2]"),
)


def _truth_rows(truth: dict[str, object]) -> list[str]:
    lines = ["", "## What the agent sees (PX4 SIH: EKF2 against SIH's truth)", "",
             "The fig8-slot flight with `--truth`: LOCAL_POSITION_NED / ATTITUDE (EKF2, what the",
             "agent and PX4's own attitude loop see) against HIL_STATE_QUATERNION (SIH's truth),",
             "after the settle time, per NED axis: mean, standard deviation about it, and the",
             "reported sample interval. The truth is timed by arrival on PX4's clock (fitted rate",
             "and least-queued offset: SIH steps PX4 in lockstep, so PX4's clock runs slower than",
             "the wall's under load).", "",
             "| flight | quantity | N mean | N std | E mean | E std | D mean | D std |",
             "| --- | --- | --- | --- | --- | --- | --- | --- |"]  # fmt: skip
    for name, t in truth.items():
        assert isinstance(t, dict)
        if "error" in t:
            lines.append(f"| {name} | failed: {t['error']} | | | | | | |")
            continue
        for key, label in TRUTH_ROWS:
            cells = []
            for ax in "NED":
                e = t.get(f"{key}_{ax}")
                ok = isinstance(e, dict)
                cells += [f"{e['err_mean']:+.3f}", f"{e['err_rms']:.3f}"] if ok else ["-", "-"]
            lines.append(f"| {name} | {label} | " + " | ".join(cells) + " |")
        iv = t["lpos_interval_ms"]
        lines.append(f"| {name} | LOCAL_POSITION_NED interval [ms], 5/50/95 % | {iv[0]:.0f} / "
                     f"{iv[1]:.0f} / {iv[2]:.0f} | | | | | |")  # fmt: skip
        lines.append(f"| {name} | PX4 clock per wall second | {t['px4_clock_per_wall']:.4f} | | "
                     "| | | |")  # fmt: skip
    return lines


def _shown_args() -> list[str]:
    """This run's arguments, with paths outside the checkout shown by name only."""
    out = []
    for a in sys.argv[1:]:
        name, eq, path = a.rpartition("=") if "=" in a else ("", "", a)
        if path.startswith("/") and not path.startswith(str(REPO)):
            path = ".../" + Path(path).name
        out.append(f"{name}{eq}{path}")
    return out


def _inner_loops(items: list[str]) -> dict[str, dict[str, object]]:
    """``NAME=FILE.json`` (from ``measure``) -> every fit of that flight (analyse)."""
    import numpy as np

    from tools.real_autopilots_measure import analyse

    out = {}
    for item in items:
        name, _, path = item.partition("=")
        raw = json.loads(Path(path).read_text())
        offsets = raw.get("truth", {}).get("clock_offset_s") or []
        spread = None
        if len(offsets) > 20:
            p5, p95 = np.percentile(offsets, [5, 95])
            spread = float(p95 - p5)
        out[name] = {
            "clock_spread_s": spread,
            "fits": analyse(raw),
            "cfg": raw.get("identify_config", {}),
            "identify": raw.get("identify", {}),
        }
    return out


def _inner_rows(inner: dict[str, dict[str, object]]) -> list[str]:
    lines = ["", "## Inner loops measured (`tools/real_autopilots.py measure`)", "",
             "Commands of `mavformation identify`'s doublets against three measurements: the",
             "attitude (g tan(tilt); PX4: SIH's ground truth HIL_STATE_QUATERNION, timed by",
             "arrival; ArduCopter: ATTITUDE), PX4's own attitude estimate (ATTITUDE, its own",
             "time stamps), the true velocity (SIH) and the agent's view (LOCAL_POSITION_NED).",
             "Fit: a = K lag_tau(u(t - d)) + b - c v per axis (docs/identify.md); 95 % intervals.",
             "", "| autopilot | axis | source | tau [s] | d [s] | tau + d [s] (95 %) | K | "
             "drag c [1/s] |", "| --- | --- | --- | --- | --- | --- | --- | --- |"]  # fmt: skip
    for name, entry in inner.items():
        fits = entry["fits"]
        assert isinstance(fits, dict)
        for axis, by_src in fits.items():
            for src in ("attitude", "attitude_estimate", "true_velocity", "agent_view"):
                f = by_src.get(src)
                if f is None:
                    continue
                if "error" in f:
                    lines.append(f"| {name} | {axis} | {src} | fit refused: {f['error']} | | | | |")
                    continue
                lo, hi = f["lag_sum_ci_s"]
                lines.append(f"| {name} | {axis} | {src} | {f['tau_s']:.3f} | {f['delay_s']:.3f} | "
                             f"{f['lag_sum_s']:.3f} ({lo:.3f}-{hi:.3f}) | {f['gain']:.2f} | "
                             f"{f['drag_1_s']:.2f} |")  # fmt: skip
        cfg = entry["cfg"]
        assert isinstance(cfg, dict)
        lines.append(f"| {name} | | steps: {cfg.get('tilt_step_deg')} deg, "
                     f"{cfg.get('thrust_step_m_s2')} m/s^2, {cfg.get('repeats')} doublets per "
                     f"axis; identify: {entry['identify']} | | | | | |")  # fmt: skip
        if entry.get("clock_spread_s") is not None:
            lines.append(f"| {name} | | truth clock mapping: 5-95 % spread of (arrival - "
                         f"time_boot_ms) {entry['clock_spread_s']:.3f} s | | | | | |")  # fmt: skip
    return lines


def render(results: dict[str, dict[str, object]], settings: str, bins: dict[str, str | None],
           inner: dict[str, dict[str, object]]) -> str:  # fmt: skip
    px4, ac = bins.get("px4"), bins.get("arducopter")
    lines = [
        "# Figures on real autopilots",
        "",
        "Generated by `tools/real_autopilots.py table` (do not edit by hand): our vehicle",
        "profiles through the offline runner (same agent and physics, simulated clock), PX4",
        "SITL (SIH) and ArduCopter SITL flown in real time inside a private network namespace,",
        "one `mavformation agent` process per vehicle. Rerun:",
        "",
        "    MAVFORMATION_PX4_BIN=.../build/px4_sitl_default/bin/px4 \\",
        "    MAVFORMATION_ARDUCOPTER_BIN=.../build/sitl/bin/arducopter \\",
        "        .venv/bin/python tools/real_autopilots.py table --out docs/real_autopilots.md",
        "",
        f"Controller settings flown: {settings}.",
        "This file: `tools/real_autopilots.py " + " ".join(_shown_args()) + "`.",
        f"PX4 binary: {'given' if px4 else 'not given (rows missing)'}; ArduCopter binary: "
        f"{'given' if ac else 'not given (rows missing)'}.",
        "",
        "## 1 vehicle on paper_fig8's slot (vehicle 1)",
        "",
        "Metrics after the scenario's settle time (8 s), from the agent's telemetry (its",
        "vehicle's LOCAL_POSITION_NED against its reference). Issue 10's targets in the header.",
        "Real time on a shared 2-core machine: the load column is the 1-minute load average",
        "during the flight (QP times and missed steps grow with it).",
        "",
        "| vehicle | "
        + " | ".join(f"{h} ({TARGET[k]})" for k, h in zip(SLOT_ROWS, SLOT_HEAD, strict=True))
        + " | load (1 min) |",
        "| --- |" + " --- |" * len(SLOT_ROWS) + " --- |",
    ]
    for name, m in results["fig8"].items():
        if isinstance(m, dict) and "error" in m:
            lines.append(f"| {name} | failed: {m['error']} |" + " |" * len(SLOT_ROWS))
        else:
            assert isinstance(m, dict)
            cells = " | ".join(_fmt(k, m[k]) for k in SLOT_ROWS)
            lines.append(f"| {name} | {cells} | {m.get('load_1min', '-')} |")
    lines += ["", "## 3 vehicles, paper_fig10 with its push on vehicle 2", "",
              "| vehicle | min 1-2 distance along y while the rule is on (D = 1 m; target >= "
              "0.95) | vehicle 2's max height error (target <= 0.3 m) | load (1 min) |",
              "| --- | --- | --- | --- |"]  # fmt: skip
    for name, m in results["fig10"].items():
        if isinstance(m, dict) and "error" in m:
            lines.append(f"| {name} | failed: {m['error']} | |")
        else:
            assert isinstance(m, dict)
            lines.append(f"| {name} | {m['min_dy_12_m']:.3f} | {m['max_height_error_2_m']:.3f} | "
                         f"{m.get('load_1min', '-')} |")  # fmt: skip
    lines += ["", "## Is the px4 profile honest?", ""]
    rms = results["rms"].get("px4 profile vs PX4 SIH")
    if isinstance(rms, dict):
        lines.append(f"Error traces |p - ref| after 8 s, px4 profile vs PX4 SIH: RMS difference "
                     f"{rms['rms_m']:.3f} m (target < 0.03 m).")  # fmt: skip
        if "rms_sih_m" in rms:
            lines += ["", f"RMS of |p - ref| itself: px4 profile {rms['rms_profile_m']:.3f} m, "
                      f"PX4 SIH {rms['rms_sih_m']:.3f} m. Where the error is driven by random "
                      "estimator errors, two honest flights are two independent draws: their "
                      "traces do not coincide, and the expected square of their difference is "
                      "the sum of the two variances of |p - ref| plus the square of the "
                      "difference of their means, however alike their statistics. One pair of "
                      "flights is one sample of it."]  # fmt: skip
    else:
        lines.append("Not measured in this run (needs the `px4` profile and the PX4 binary).")
    if results.get("truth"):
        lines += _truth_rows(results["truth"])
    lines += _inner_rows(inner)
    lines += ["", "## How the real autopilots are flown", "", *NOTES, _drag_floor(), ""]
    return "\n".join(lines)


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
    t.set_defaults(func=cmd_table)
    from tools import real_autopilots_swarm as swarm_fig

    w = sub.add_parser("swarm", help="Fig 10 as `mavformation swarm` per vehicle kind")
    w.add_argument("--out", default=str(REPO / "docs" / "real_autopilots_swarm.md"))
    w.add_argument("--json", help="raw results (default: --out with .json)")
    w.add_argument("--runs", default=str(REPO / "runs" / "real_autopilots_swarm"))
    w.add_argument("--only", nargs="+", choices=[c[1] for c in swarm_fig.CASES])
    w.add_argument("--from-json", metavar="JSON", help="render saved results, fly nothing")
    w.set_defaults(func=swarm_fig.main)
    args = p.parse_args(argv)
    ensure_netns([sys.executable, str(Path(__file__).resolve()), *(argv or sys.argv[1:])])
    rc: int = args.func(args)
    return rc


if __name__ == "__main__":
    sys.exit(main())
