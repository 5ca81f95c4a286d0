"""Fig 10 as `mavformation swarm`, one command per vehicle kind: our profiles (sim-vehicles) and
real autopilots (PX4 SIH, ArduCopter SITL), all in real time, measured from each run directory.

    MAVFORMATION_PX4_BIN=... MAVFORMATION_ARDUCOPTER_BIN=... \\
        .venv/bin/python tools/real_autopilots.py swarm --out docs/real_autopilots_swarm.md

Per run: the tracking error after the settle time (worst vehicle, summary.json), the 1-2
distance along y while D = [0 1 0] is on (target >= 0.95 m; the telemetry), vehicle 2's max
height error, the agents' command latency (state received -> setpoint sent, p50/p99 of the
worst agent, their "done" lines), the control steps missed (steps the vehicle's clock shows no
answer for, ``own_missed``, over all steps), the QP p50 and the 1-minute load. The results go to
a JSON beside the document (``--json``), which ``--from-json`` renders again without flying.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

REPO = Path(__file__).resolve().parents[1]
FIG10 = REPO / "tools" / "scenarios" / "paper_fig10.toml"
CASES: tuple[tuple[str, str, list[str]], ...] = (
    ("our `ideal` (sim-vehicles)", "sim_ideal", ["--profile", "ideal"]),
    ("our `px4` (sim-vehicles)", "sim_px4", ["--profile", "px4"]),
    ("our `arducopter` (sim-vehicles)", "sim_arducopter", ["--profile", "arducopter"]),
    ("PX4 SIH", "px4_sih", ["--vehicles", "px4-sih"]),
    ("PX4 SIH, `--profile px4`", "px4_sih_lag", ["--vehicles", "px4-sih", "--profile", "px4"]),
    ("ArduCopter SITL", "arducopter_sitl", ["--vehicles", "ardupilot-sitl"]),
    ("ArduCopter SITL, `--profile arducopter`", "arducopter_sitl_lag",
     ["--vehicles", "ardupilot-sitl", "--profile", "arducopter"]),
    ("PX4 SIH, `--profile px4`, altitude band off", "px4_sih_lag_noband",
     ["--vehicles", "px4-sih", "--profile", "px4", "--set", "controller.altitude_band_m=0.0"]),
    ("PX4 SIH, `--profile px4`, Delta u bound 0.2 m/s^2", "px4_sih_lag_du",
     ["--vehicles", "px4-sih", "--profile", "px4", "--set", "controller.delta_u_max_m_s2=0.2"]),
    ("our `arducopter` (sim-vehicles), push scaled to its mass", "sim_arducopter_scaled",
     ["--profile", "arducopter"]),
    ("ArduCopter SITL, `--profile arducopter`, push scaled to its mass",
     "arducopter_sitl_lag_scaled", ["--vehicles", "ardupilot-sitl", "--profile", "arducopter"]),
)  # fmt: skip
SCALED = {"sim_arducopter_scaled", "arducopter_sitl_lag_scaled"}
"""Cases flown on a copy of the scenario whose every push is scaled by the mass ratio of the
profile's airframe to the file's (scaled_scenario): the file's acceleration, so the same share
of the lateral authority g tan(phi_max) cos(pi/8), an acceleration whatever the mass."""


def _profile(extra: list[str]) -> str | None:
    return extra[extra.index("--profile") + 1] if "--profile" in extra else None


def scaled_scenario(src: Path, dst: Path, profile: str) -> Path:
    """``src`` with every disturbance's force times m(profile) / m(file) of its vehicle."""
    import tomllib

    from tomli_w import dumps

    from mavformation.scenario.airframes import vehicle_params
    from mavformation.scenario.load import load_scenario, profile_overrides

    plain, prof = load_scenario(src, []), load_scenario(src, list(profile_overrides(profile)))
    mass = {v.vehicle_id: vehicle_params(v).mass_kg for v in plain.vehicles}
    mass_p = {v.vehicle_id: vehicle_params(v).mass_kg for v in prof.vehicles}
    doc = tomllib.loads(src.read_text())
    for d in doc.get("disturbances", []):
        k = mass_p[d["vehicle_id"]] / mass[d["vehicle_id"]]
        d["force_enu_n"] = [round(k * f, 6) for f in d["force_enu_n"]]
    doc["name"] = f"{doc['name']}_push_x_mass_{profile}"
    dst.parent.mkdir(parents=True, exist_ok=True)
    dst.write_text(f"# {src.name}, every push times m({profile}) / m(file) (real_autopilots_"
                   f"swarm.scaled_scenario)\n" + dumps(doc))  # fmt: skip
    return dst


def done_lines(run: Path) -> list[dict[str, Any]]:
    out = []
    for log in sorted(run.glob("agent_*.log")):
        for ln in log.read_text(errors="replace").splitlines():
            if ln.startswith('{"vehicle"') and '"done": true' in ln:
                out.append(json.loads(ln))
    return out


def measure(run: Path, scenario: Path = FIG10) -> dict[str, Any]:
    from mavformation.scenario.load import load_scenario
    from tools import real_autopilots_cases as cases

    summary = json.loads((run / "summary.json").read_text())
    sc = load_scenario(scenario, [])
    rule_from = min(c.active_from_s for v in sc.vehicles for c in v.collision)
    f10 = cases.fig10_metrics(cases.read_telemetry(run / "telemetry.csv"), rule_from)
    thrust_at_bounds = {}
    c = sc.controller
    for vid, t in cases.read_telemetry(run / "telemetry.csv").items():
        f = t["thrust_n"]  # the command's collective thrust, within 1 % of f_min or f_max
        tol = 0.01 * (c.f_max_n - c.f_min_n)
        at = (f <= c.f_min_n + tol) | (f >= c.f_max_n - tol)
        thrust_at_bounds[str(vid)] = float(np.mean(at[t["t_s"] >= 0.0]))
    done = done_lines(run)
    lat = [d["latency_ms"] for d in done if d.get("latency_ms")]
    steps = sum(d["steps"] for d in done)
    missed = sum(d["own_missed"] for d in done)
    return {
        "max_tracking_error_m": max(summary["max_tracking_error_m"].values()),
        "min_dy_12_m": f10["min_dy_12_m"],
        "max_height_error_2_m": f10["max_height_error_2_m"],
        "max_constraint_violation_m": summary["max_constraint_violation_m"],
        "latency_p50_ms": max(x["p50_ms"] for x in lat) if lat else None,
        "latency_p99_ms": max(x["p99_ms"] for x in lat) if lat else None,
        "missed_share": missed / (steps + missed) if steps + missed else None,
        "qp_p50_ms": summary["qp_solve_us"]["p50"] / 1e3,
        "agents_done": len(done),
        "thrust_at_bounds": thrust_at_bounds,
    }


def fly(
    slug: str,
    extra: list[str],
    runs: Path,
    bins: dict[str, str | None],
    scenario: Path = FIG10,
) -> dict[str, Any]:
    run = runs / slug
    prof = _profile(extra)
    if slug in SCALED and prof is not None:
        scenario = scaled_scenario(scenario, runs / f"{slug}.toml", prof)
    cmd = [sys.executable, "-m", "mavformation.cli", "swarm", str(scenario), "--out", str(run),
           "--quiet", *extra]  # fmt: skip
    if "px4-sih" in extra:
        if not bins["px4"]:
            return {"error": "not flown: MAVFORMATION_PX4_BIN unset"}
        cmd += ["--px4-bin", bins["px4"]]
    if "ardupilot-sitl" in extra:
        if not bins["arducopter"]:
            return {"error": "not flown: MAVFORMATION_ARDUCOPTER_BIN unset"}
        cmd += ["--arducopter-bin", bins["arducopter"]]
    load0 = os.getloadavg()[0]
    push, share = push_of(scenario, prof)
    t0 = time.monotonic()
    log = runs / f"{slug}.log"
    with log.open("w") as fh:
        rc = subprocess.run(cmd, stdout=fh, stderr=subprocess.STDOUT, timeout=900).returncode
    row: dict[str, Any] = {"rc": rc, "wall_s": round(time.monotonic() - t0, 1),
                           "load_1min": round((load0 + os.getloadavg()[0]) / 2, 1),
                           "load_start": round(load0, 1), "push_m_s2": push,
                           "push_share": share}  # fmt: skip
    if rc != 0:
        row["error"] = f"swarm exited {rc}: " + log.read_text(errors="replace")[-300:]
        return row
    row.update(measure(run, scenario))
    winds = run / "winds.json"
    if winds.exists():
        w = json.loads(winds.read_text())
        row["winds"] = w["events"]
        setup = [m["setup"] for m in w["models"].values() if "setup" in m]
        if setup:
            row["wind_setup"] = setup[0]
    return row


def push_of(scenario: Path, profile: str | None) -> tuple[float, float]:
    """Vehicle 2's push on ``scenario`` flown on ``profile``'s airframe: |F| / m [m/s^2], and
    its share of the lateral authority g tan(phi_max) cos(pi/8) (the 8-faced pyramid's)."""
    import math

    from mavformation.scenario.airframes import vehicle_params
    from mavformation.scenario.load import load_scenario, profile_overrides

    sc = load_scenario(scenario, list(profile_overrides(profile)) if profile else [])
    d = next(d for d in sc.disturbances if d.vehicle_id == 2)
    v2 = next(v for v in sc.vehicles if v.vehicle_id == 2)
    a = math.hypot(*d.force_enu_n) / vehicle_params(v2).mass_kg
    c = sc.controller
    return a, a / (c.g_m_s2 * math.tan(math.radians(c.phi_max_deg)) * math.cos(math.pi / 8))


def push_m_s2(name: str) -> float | None:
    """Vehicle 2's push as an acceleration, |F| / m, on the scenario its row flies (a profile
    changes the vehicles' airframe, and with it the mass the same force pushes)."""
    import math

    from mavformation.scenario.airframes import vehicle_params
    from mavformation.scenario.load import load_scenario, profile_overrides

    base = name.split(", flight ")[0]  # the same case flown again (merged)
    extra = next((c[2] for c in CASES if c[0] == base), None)
    if extra is None:
        return None
    prof = extra[extra.index("--profile") + 1] if "--profile" in extra else None
    sc = load_scenario(FIG10, list(profile_overrides(prof)) if prof else [])
    d = next(d for d in sc.disturbances if d.vehicle_id == 2)
    m = next(vehicle_params(v).mass_kg for v in sc.vehicles if v.vehicle_id == 2)
    return math.hypot(*d.force_enu_n) / m


SCALED_NOTE = (
    'Rows "push scaled to its mass" fly a copy of the scenario whose push is the file\'s force',
    "times the mass ratio of the profile's airframe to the file's (`scaled_scenario`, written",
    "into the run directory): the file's acceleration, the same share of the lateral authority",
    "g tan(phi_max) cos(pi/8) (in brackets), which is an acceleration whatever the mass. That is",
    "the file's test (a push just inside what the vehicle can answer) on the heavier airframe.",
)


def _f(v: Any, fmt: str) -> str:
    return "-" if v is None else format(v, fmt)


def render(doc: dict[str, Any], shown: str, json_name: str = "real_autopilots_swarm.json") -> str:
    """The document of ``doc``; one with a ``scenario`` (flown with ``--scenario``) names it
    and gives each row's push as flown, with its share of the authority."""
    scenario = doc.get("scenario", "tools/scenarios/paper_fig10.toml")
    lines = [
        "# Fig 10 as one `mavformation swarm` command, our vehicles and real autopilots",
        "",
        "Generated by `tools/real_autopilots.py swarm` (do not edit by hand; raw results in",
        f"[{json_name}]({json_name})). Each row is one command,",
        f"`mavformation swarm {scenario}` plus the flags of its row, in real",
        "time: our profiles on sim-vehicles (`--profile NAME`), PX4 SIH (`--vehicles px4-sih`) and",
        "ArduCopter SITL (`--vehicles ardupilot-sitl`), one autopilot per vehicle homed at its",
        "start, taken off by its agent, t = 0 agreed over Zenoh, vehicle 2's push as the",
        "simulator's wind (mavformation/launch/sitl_wind.py). `--profile NAME` sets the MPC's",
        "inner-loop model (and, on sim-vehicles, the vehicles' profile); without it the MPC is",
        "the scenario's own, the paper's double integrator. Rerun:",
        "",
        "    MAVFORMATION_PX4_BIN=.../bin/px4 MAVFORMATION_ARDUCOPTER_BIN=.../bin/arducopter \\",
        "        .venv/bin/python tools/real_autopilots.py swarm"
        + (f" --scenario {scenario}" if "scenario" in doc else ""),
        "",
        f"This file: `{shown}`; commit {doc['commit']}.",
        "Real time on a shared 2-core machine: latency, missed steps and QP times grow with the",
        "load column (1-minute load average during the run); a row flown at a load well above 2",
        "is load-affected, and its control figures with it.",
        "",
        "The push is the scenario's force on the scenario's vehicle: `--profile arducopter`",
        "flies 3 kg airframes (docs/vehicle_profiles.md), so the same force is a smaller",
        "acceleration there (column 2) and a weaker wind on ArduCopter SITL.",
        *SCALED_NOTE * any("push scaled to its mass" in n for n in doc["results"]),
        "",
        "| vehicles | vehicle 2's push [m/s^2] | max tracking error after 8 s [m] | min 1-2 "
        "distance along y, rule on [m] (>= 0.95) | vehicle 2 max height error [m] | max rule "
        "violation [m] | latency p50 / p99 [ms] | missed steps | QP p50 [ms] | load (1 min) |",
        "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |",
    ]
    for name, r in doc["results"].items():
        if "push_m_s2" in r:
            push = f"{r['push_m_s2']:.2f} ({100 * r['push_share']:.0f} %)"
        else:
            push = _f(push_m_s2(name), ".2f")
        if "error" in r:
            lines.append(f"| {name} | {push} | {r['error'].splitlines()[0][:120]} | | | | | | | |")
            continue
        miss = "-" if r["missed_share"] is None else f"{100 * r['missed_share']:.1f} %"
        lines.append(
            f"| {name} | {push} | {r['max_tracking_error_m']:.3f} | {r['min_dy_12_m']:.3f} | "
            f"{r['max_height_error_2_m']:.3f} | {r['max_constraint_violation_m']:.3f} | "
            f"{_f(r['latency_p50_ms'], '.1f')} / {_f(r['latency_p99_ms'], '.1f')} | {miss} | "
            f"{r['qp_p50_ms']:.2f} | {r['load_1min']} |"
        )
    bounds = {n: r["thrust_at_bounds"] for n, r in doc["results"].items()
              if "thrust_at_bounds" in r}  # fmt: skip
    if bounds:
        lines += [
            "",
            "Share of each vehicle's control steps whose commanded thrust sits at "
            "f_min or f_max (within 1 % of the range; a vertical limit cycle shows as a "
            "large share):",
            "",
            "| vehicles | vehicle 1 | vehicle 2 | vehicle 3 |",
            "| --- | --- | --- | --- |",
        ]
        for n, b in bounds.items():
            lines.append(f"| {n} | " + " | ".join(f"{100 * b[k]:.0f} %" for k in sorted(b)) + " |")
    lines += ["", "Vehicle 2's wind as set (PARAM_SET echoed by the vehicle), against its "
              "mission time:", ""]  # fmt: skip
    for name, r in doc["results"].items():
        if r.get("wind_setup"):
            set_ = ", ".join(f"{k} = {v:g}" for k, v in r["wind_setup"].items())
            lines.append(f"- {name}: {set_} before the first wind (sitl_wind.py)")
        for e in r.get("winds", []):
            late = e["confirmed_late_s"]
            when = "never" if late is None else f"{1e3 * late:.1f} ms after it"
            lines.append(f"- {name}: t = {e['t_s']:g} s, {e['param']} = {e['value'] + 0.0:g}, "
                         f"echoed {when}")  # fmt: skip
    lines.append("")
    return "\n".join(lines)


def merged(files: list[str]) -> dict[str, Any]:
    """Saved results ``FILE[:SLUG,...]`` (only those cases of that file), rows of the later
    files after the first's: a row name seen before gets ", flight N" (the case flown again)."""
    doc: dict[str, Any] = {"commit": "", "results": {}}
    seen: dict[str, int] = {}
    commits = []
    for item in files:
        item, _, runs = item.partition("@")
        f, _, only = item.partition(":")
        keep = {c[0] for c in CASES if c[1] in only.split(",")} if only else None
        d = json.loads(Path(f).read_text())
        commits.append(d["commit"])
        if d.get("scenario") != doc.setdefault("scenario", d.get("scenario")):
            raise SystemExit(f"error: {f}: flew {d.get('scenario')}, not {doc['scenario']}")
        for name, row in d["results"].items():
            if keep is not None and name not in keep:
                continue
            if runs:  # measured again from its run directory (this checkout's measure)
                slug = next(c[1] for c in CASES if c[0] == name)
                scen = REPO / d.get("scenario", str(FIG10.relative_to(REPO)))
                if slug in SCALED:
                    scen = Path(runs) / f"{slug}.toml"
                row = {**row, **measure(Path(runs) / slug, scen)}
            seen[name] = seen.get(name, 0) + 1
            doc["results"][name if seen[name] == 1 else f"{name}, flight {seen[name]}"] = row
    doc["commit"] = ", ".join(dict.fromkeys(commits))
    order = {c[0]: i for i, c in enumerate(CASES)}

    def key(name: str) -> tuple[int, str]:
        base = name.split(", flight ")[0]
        return (order.get(base, len(order)), name)

    if doc["scenario"] is not None:  # a case's flights together, in CASES' order
        doc["results"] = {k: doc["results"][k] for k in sorted(doc["results"], key=key)}
    if doc["scenario"] is None:
        del doc["scenario"]
    return doc


def main(args: Any) -> int:
    from tools.real_autopilots_procs import ARDUCOPTER_ENV, PX4_ENV, binary

    out = Path(args.out)
    js = Path(args.json) if args.json else out.with_suffix(".json")
    scenario = Path(args.scenario).resolve()
    given = scenario != FIG10
    shown = "tools/real_autopilots.py swarm" + (" --from-json" if args.from_json else "")
    if args.from_json:
        doc = merged(args.from_json)
        if args.json:
            js.write_text(json.dumps(doc, indent=1) + "\n")
    else:
        runs = Path(args.runs)
        runs.mkdir(parents=True, exist_ok=True)
        px4, ac = binary(PX4_ENV), binary(ARDUCOPTER_ENV)
        bins = {"px4": str(px4) if px4 else None, "arducopter": str(ac) if ac else None}
        head = subprocess.run(["git", "-C", str(REPO), "rev-parse", "--short", "HEAD"],
                              capture_output=True, text=True).stdout.strip()  # fmt: skip
        doc = {"commit": head, "results": {}}
        if given:
            doc["scenario"] = str(scenario.relative_to(REPO))
        for name, slug, extra in CASES:
            if args.only and slug not in args.only:
                continue
            doc["results"][name] = fly(slug, extra, runs, bins, scenario)
            print(name, {k: v for k, v in doc["results"][name].items() if k != "winds"},
                  flush=True)  # fmt: skip
        js.write_text(json.dumps(doc, indent=1) + "\n")
    out.write_text(render(doc, shown, js.name))
    print(out.read_text())
    return 0
