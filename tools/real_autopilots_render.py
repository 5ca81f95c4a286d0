"""docs/real_autopilots.md from the results of `tools/real_autopilots.py table` (the rendering
only: tools/real_autopilots.py flies)."""

from __future__ import annotations

import json
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
FIG8 = REPO / "tools" / "scenarios" / "paper_fig8.toml"

SLOT_ROWS = ("tilt_mean_deg", "sway_pp_m", "max_error_m", "rescued_share", "qp_p50_ms")
SLOT_HEAD = ("commanded tilt mean [deg]", "sway p-p [m]", "max error [m]", "rescued QPs",
             "QP p50 [ms]")  # fmt: skip
TARGET = {"tilt_mean_deg": "< 2", "sway_pp_m": "< 0.05", "max_error_m": "<= 0.08",
          "rescued_share": "< 5 %", "qp_p50_ms": "< 0.3"}  # fmt: skip
MET = {"tilt_mean_deg": lambda v: v < 2.0, "sway_pp_m": lambda v: v < 0.05,
       "max_error_m": lambda v: v <= 0.08, "rescued_share": lambda v: v < 0.05,
       "qp_p50_ms": lambda v: v < 0.3}  # fmt: skip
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
    "- What bounds fig8's slot on PX4 SIH: EKF2. The agent flies EKF2's position (the truth "
    "rows above: off the true position by a wandering error), and PX4 holds EKF2's attitude, "
    "whose tilt error is an acceleration the agent does not see ([real_autopilots_ekf.md]"
    "(real_autopilots_ekf.md)). The sway, split by frequency against both errors in PX4's own "
    "logs ([real_autopilots_sway.md](real_autopilots_sway.md), `tools/real_autopilots.py "
    "sway`): in its lowest band it follows the tilt error's wander, from 0.5 Hz up EKF2's "
    "position error, amplified by the loop near the crossover the inner loop's delay allows. "
    "Our `px4` profile carries both errors (the position error fitted on that page); without "
    "them it is the profile's step responses (docs/vehicle_profiles.md), on which the "
    "lag-aware MPC holds the slot well inside the targets (docs/mpc.md).",
    "- Rows named `..., disturbance observer T = ...`: the same flight with the px4 MPC and "
    '`disturbance_observer_tau_s` = T (`--set`, `--label`; docs/mpc.md, "Offset-free: the '
    "disturbance observer\"): the unseen acceleration estimated from EKF2's position and held "
    "over the horizon; `..., preset (observer T = 0.1 s)`: the px4 preset, which now sets it. "
    "A faster estimate differentiates more of EKF2's position noise into the command, a "
    "slower one leaves the tilt error's wander longer unanswered.",
    "- Fig 10 on three PX4 SIH with the px4 preset's observer (`--profile px4`), beside our "
    "`px4` profile on sim-vehicles, two flights each: [real_autopilots_swarm_observer.md]"
    "(real_autopilots_swarm_observer.md) (`tools/real_autopilots.py swarm --only px4_sih_lag "
    "sim_px4`).",
    "- Our `px4` (offline) rows: the profile carries EKF2's position error "
    "(sim_vehicles/physics/px4_estimator.py, `PositionError`) in the rows named `..., preset "
    "(observer T = 0.1 s)` (flown offline again after the fit, `--skip-px4`, merged over the "
    "SIH flights' own) and not in the rows before them (flown before it was added).",
    "- `agent_view` is what the MPC sees (EKF2's LOCAL_POSITION_NED velocity); where its fit is "
    "refused, `mavformation identify` refuses to print values for that vehicle.",
    "- Fig 10 with the half-space rule and altitude first "
    "(tools/scenarios/paper_fig10_halfspace.toml) on three PX4 SIH (`--profile px4`) and "
    "three ArduCopter SITL (`--profile arducopter`), beside our profiles on sim-vehicles, "
    "each row flown twice with the load recorded: "
    "[real_autopilots_swarm_halfspace.md](real_autopilots_swarm_halfspace.md) "
    "(`tools/real_autopilots.py swarm --scenario "
    "tools/scenarios/paper_fig10_halfspace.toml`). `--profile arducopter` flies 3 kg "
    "airframes: the file's force is a third of the file's acceleration there, a third of "
    "the share of the lateral authority (an acceleration, g tan(phi_max) cos(pi/8), "
    "whatever the mass) that makes Fig 10 a test. The fair test is the file's acceleration,"
    " the rows `push scaled to its mass` (the force times the mass ratio).",
    "- ArduCopter SITL's wind, before the launcher set SIM_WIND_T = 1 and SIM_WIND_TC = 0.1"
    " s (mavformation/launch/sitl_wind.py): under SITL's defaults the wind is scaled by "
    "sqrt(h / 60 m) below 60 m and slewed in with a 5 s time constant, so at Fig 10's 2 m "
    "the vehicle met a small part of the push the wind was computed for. The ArduCopter "
    "SITL rows of [real_autopilots_swarm.md](real_autopilots_swarm.md) (and issue 10's "
    "SIM_WIND flights) were flown so: they do not test Fig 10's push. The half-space page's"
    " rows name the setup they were flown with.",
    "- The paper figures offline per profile, from the paper's files and their half-space "
    "twins, against tests/test_paper_figures.py's tolerances, and what keeps Fig 8 on the "
    "`px4` profile above 5 cm (parts of the profile's EKF2 model switched off): "
    "[real_autopilots_paper_figures.md](real_autopilots_paper_figures.md) "
    "(`tools/lag_paper_table.py`).",
    "- Not met on PX4 SIH with `--profile px4` and the half-space file: in every flight "
    "vehicle 3 (no rule, not pushed, the longest way to its slot, at the tilt cap) commands"
    " its thrust at f_min or f_max for a large share of its steps (the thrust table of "
    "[real_autopilots_swarm_halfspace.md](real_autopilots_swarm_halfspace.md)): a vertical "
    "limit cycle, which spread to vehicle 2 in the flights where vehicle 2 climbed past 0.3"
    " m and to all three in the flight whose 1-2 distance broke. It is not seen with the "
    "paper's MPC on PX4 SIH (the same file) nor, beyond a few per cent on vehicle 2, on our"
    " `px4` profile on sim-vehicles, and the flights with the altitude band off (`--set "
    "controller.altitude_band_m=0.0`) have none on vehicle 3 but let vehicle 2 climb (in "
    "one of them through the 1-2 distance): the band's rows, which vehicle 3 rides while "
    "the cone's edge buys lateral force with thrust, against PX4 SIH's vertical response to"
    " thrust at the tilt cap, which our `px4` profile does not reproduce, are the suspect. "
    "Not fixed here.",
    "- The same PX4 SIH row with the paper's Delta u bound (`--set "
    "controller.delta_u_max_m_s2=0.2`, which the px4 preset turns off: docs/mpc.md): no "
    "vehicle's thrust at its bounds in either flight, and the 1-2 distance broken in both "
    "(docs/mpc.md: the bound delays the answer to a push). The limit cycle is not the only "
    "miss: with the push at 99 % of the authority, PX4 SIH's EKF2 tilt error (docs/mpc.md, "
    '"What bounds them") and the answer\'s speed decide the flight as well.',
    "- paper_fig10 (the paper's rule, no band) on ArduCopter SITL again with the wind as "
    "set (the launcher's SIM_WIND_T/TC setup), the paper's MPC and `--profile arducopter` "
    "with the push scaled to its mass: "
    "[real_autopilots_swarm_wind.md](real_autopilots_swarm_wind.md) "
    "(`tools/real_autopilots.py swarm --only arducopter_sitl arducopter_sitl_lag_scaled`). "
    "Rows flown while another session's swarm loaded the machine miss a large share of "
    "their control steps (the missed-steps column) and say nothing about the controller.",
)


def _fmt(k: str, v: float) -> str:
    if v != v:  # NaN
        return "-"
    return f"{100 * v:.1f} %" if k == "rescued_share" else f"{v:.3f}"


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


def shown_args() -> list[str]:
    """This run's arguments, with paths outside the checkout shown by name only."""
    out = []
    for a in sys.argv[1:]:
        name, eq, path = a.rpartition("=") if "=" in a else ("", "", a)
        if path.startswith("/") and not path.startswith(str(REPO)):
            path = ".../" + Path(path).name
        out.append(f"{name}{eq}{path}")
    return out


def inner_loops(items: list[str]) -> dict[str, dict[str, object]]:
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
        "This file: `tools/real_autopilots.py " + " ".join(shown_args()) + "`.",
        f"PX4 binary: {'given' if px4 else 'not given (rows missing)'}; ArduCopter binary: "
        f"{'given' if ac else 'not given (rows missing)'}.",
        "",
        "## 1 vehicle on paper_fig8's slot (vehicle 1)",
        "",
        "Metrics after the scenario's settle time (8 s), from the agent's telemetry (its",
        "vehicle's LOCAL_POSITION_NED against its reference). Issue 10's targets in the header.",
        "Real time on a shared 2-core machine: the load column is the 1-minute load average",
        "during the flight (QP times and missed steps grow with it); steps: the agent's",
        "telemetry rows after settling (one per 20 ms control step it flew: fewer are steps it",
        "missed).",
        "",
        "| vehicle | "
        + " | ".join(f"{h} ({TARGET[k]})" for k, h in zip(SLOT_ROWS, SLOT_HEAD, strict=True))
        + " | load (1 min) | steps | targets not met |",
        "| --- |" + " --- |" * len(SLOT_ROWS) + " --- | --- | --- |",
    ]
    for name, m in results["fig8"].items():
        if isinstance(m, dict) and "error" in m:
            lines.append(f"| {name} | failed: {m['error']} |" + " |" * (len(SLOT_ROWS) + 2))
        else:
            assert isinstance(m, dict)
            cells = " | ".join(_fmt(k, m[k]) for k in SLOT_ROWS)
            missed = [h for k, h in zip(SLOT_ROWS, SLOT_HEAD, strict=True) if not MET[k](m[k])]
            lines.append(f"| {name} | {cells} | {m.get('load_1min', '-')} | "
                         f"{m.get('n_steps', '-')} | "
                         f"{', '.join(missed) if missed else 'none: all met'} |")  # fmt: skip
    lines += ["", "## 3 vehicles, paper_fig10 with its push on vehicle 2", "",
              "| vehicle | min 1-2 distance along y while the rule is on (D = 1 m; target >= "
              "0.95) | vehicle 2's max height error (target <= 0.3 m) | load (1 min) |",
              "| --- | --- | --- | --- |"]  # fmt: skip
    if not results["fig10"]:
        lines.append("| not flown in this run (`--only fig8`); Fig 10 as one swarm command: "
                     "[real_autopilots_swarm.md](real_autopilots_swarm.md) | | |")  # fmt: skip
    for name, m in results["fig10"].items():
        if isinstance(m, dict) and "error" in m:
            lines.append(f"| {name} | failed: {m['error']} | |")
        else:
            assert isinstance(m, dict)
            lines.append(f"| {name} | {m['min_dy_12_m']:.3f} | {m['max_height_error_2_m']:.3f} | "
                         f"{m.get('load_1min', '-')} |")  # fmt: skip
    lines += ["", "## Is the px4 profile honest?", "",
              "Each PX4 SIH flight beside its offline twin on our `px4` profile, and the "
              "estimator error behind the difference: [real_autopilots_compare.md]"
              "(real_autopilots_compare.md) (`tools/real_autopilots.py compare`), "
              "[real_autopilots_ekf.md](real_autopilots_ekf.md) (`tools/real_autopilots.py "
              "ekf`)."]  # fmt: skip
    if results.get("truth"):
        lines += _truth_rows(results["truth"])
    lines += _inner_rows(inner)
    lines += ["", "## How the real autopilots are flown", "", *NOTES, _drag_floor(), ""]
    return "\n".join(lines)
