"""Measure the vehicle profiles (docs/vehicle_profiles.md): inner-loop step responses, and how
today's MPC flies a scenario on each profile.

    .venv/bin/python tools/profile_response.py steps                 # step-response table
    .venv/bin/python tools/profile_response.py flight tools/scenarios/paper_fig8.toml
    .venv/bin/python tools/profile_response.py all --write docs/vehicle_profiles.md

``--write FILE`` replaces the text between ``<!-- profile_response:NAME -->`` and
``<!-- /profile_response:NAME -->`` in FILE with the table (NAME = steps or flight).
"""

from __future__ import annotations

import argparse
import csv
import dataclasses
import math
import sys
import tempfile
from pathlib import Path

import numpy as np

from mavformation.config import load_scenario
from mavformation.scenario import run_scenario
from sim_vehicles.airframe import Airframe
from sim_vehicles.inner_loops import Px4InnerLoop
from sim_vehicles.profiles import PROFILE_NAMES, get_profile
from sim_vehicles.step_response import StepFigures, attitude_step, thrust_step

ROOT = Path(__file__).resolve().parents[1]


def _ms(v: float) -> str:
    return "-" if math.isnan(v) else f"{1000.0 * v:.0f}"


def steps_table() -> str:
    """One row per profile: 5 deg and 30 deg roll steps from hover, and a 0.05 thrust step."""
    head = (
        "| profile | 5° roll: delay (10 %) ms | rise 63 % ms | mean lag ms | overshoot % "
        "| 30° roll: rise 63 % ms | peak rate °/s "
        "| thrust step 0.05: rise 63 % ms | mean lag ms |\n"
        "| --- | --- | --- | --- | --- | --- | --- | --- | --- |\n"
    )
    rows = []
    cases: list[tuple[str, StepFigures, StepFigures, StepFigures]] = []
    for name in PROFILE_NAMES:
        s, big, t = attitude_step(name, 5.0, 4.0), attitude_step(name, 30.0, 4.0), thrust_step(name)
        cases.append((f"`{name}`", s, big, t))
        if name == "px4":  # the faster PX4 tuning
            s12, big12 = (attitude_step(name, d, 4.0, airframe=_px4_roll_p(12.0)) for d in (5, 30))
            cases.append(("`px4`, MC_ROLL_P = 12", s12, big12, t))
    for label, s, big, t in cases:
        rows.append(
            f"| {label} | {_ms(s.delay_s)} | {_ms(s.rise_63_s)} | {_ms(s.mean_lag_s)} "
            f"| {s.overshoot_pct:.1f} | {_ms(big.rise_63_s)} | {big.peak_rate_deg_s:.0f} "
            f"| {_ms(t.rise_63_s)} | {_ms(t.mean_lag_s)} |"
        )
    return head + "\n".join(rows) + "\n"


# PX4 SIH (release/1.18 @ 6a1c5329, SIH quadx defaults) as measured by the "sitl" helper with
# `tools/real_autopilots.py measure --autopilot px4 --tilt-deg 5|3` (branch sitl; its table in
# /work/coord/measurements.md, runs of 09:05 and 09:10 UTC): first-order + delay fits of
# command -> acceleration, tau + d with 95 % intervals [s]; linear drag [1/s]; true hover.
REAL_PX4 = {
    "attitude_5deg": "0.26 (0.22-0.305)",
    "attitude_3deg": "0.29 (0.185-0.405)",
    "thrust_5deg": "0.15 (0.14-0.16)",
    "thrust_3deg": "0.165 (0.16-0.17)",
    "drag": "0.94-1.00",
    "hover": "0.489-0.490",
    "mpc_thr_hover": "0.5",
}


def real_table() -> str:
    """The px4 profile's figures beside PX4 SIH's as measured (REAL_PX4)."""
    from sim_vehicles.profiles import advertised_hover_thrust

    prof = get_profile("px4")
    p = prof.airframe
    a5, a3, t = attitude_step("px4", 5.0, 4.0), attitude_step("px4", 3.0, 4.0), thrust_step("px4")
    r = REAL_PX4
    thrust_real = f"{r['thrust_5deg']}; {r['thrust_3deg']} at 3°"
    hover_adv = advertised_hover_thrust(prof.gains, p)
    rows = [
        ("roll/pitch command -> acceleration, tau + d (5°)", f"{a5.mean_lag_s:.3f}",
         r["attitude_5deg"]),
        ("the same at 3°", f"{a3.mean_lag_s:.3f}", r["attitude_3deg"]),
        ("thrust -> vertical acceleration, tau + d", f"{t.mean_lag_s:.3f}", thrust_real),
        ("linear drag [1/s]", f"{p.linear_drag_n_s_m / p.mass_kg:.2f}", r["drag"]),
        ("true hover thrust", f"{p.hover_thrust_norm:.4f}", r["hover"]),
        ("MPC_THR_HOVER advertised", f"{hover_adv:.1f}", r["mpc_thr_hover"]),
    ]  # fmt: skip
    head = (
        "| quantity [s unless stated] | `px4` profile (mean lag) | PX4 SIH measured (fit, 95 %) |\n"
        "| --- | --- | --- |\n"
    )
    return head + "\n".join(f"| {a} | {b} | {c} |" for a, b, c in rows) + "\n"


def _px4_roll_p(roll_p: float) -> Airframe:
    """The px4 profile's airframe, hovering, with MC_ROLL_P = MC_PITCH_P = ``roll_p``."""
    prof = get_profile("px4")
    assert prof.gains is not None
    gains = dataclasses.replace(prof.gains, roll_p_1_s=roll_p, pitch_p_1_s=roll_p)
    return Airframe(
        prof.airframe,
        (0.0, 0.0, -10.0),
        ground_z_ned_m=None,
        inner_loop=Px4InnerLoop(gains),  # type: ignore[arg-type]
        angular_damping_n_m_s=prof.angular_damping_n_m_s,
    )


def flight_figures(telemetry: Path, settle_s: float, ts_s: float) -> dict[int, dict[str, float]]:
    """Per vehicle after ``settle_s``: commanded tilt mean/max [deg], max error [m], horizontal
    sway peak to peak [m] (largest of x, y), its dominant frequency [Hz], rescued QPs [%]."""
    with telemetry.open() as f:
        rows = list(csv.DictReader(f))
    out: dict[int, dict[str, float]] = {}
    for vid in sorted({int(r["vehicle"]) for r in rows}):
        rr = [r for r in rows if int(r["vehicle"]) == vid and float(r["t_s"]) >= settle_s]
        tilt = np.array([float(r["tilt_deg"]) for r in rr])
        err = np.array([[float(r[f"{a}_m"]) - float(r[f"ref_{a}_m"]) for a in "xyz"] for r in rr])
        p2p = [float(err[:, i].max() - err[:, i].min()) for i in range(2)]
        power = sum(np.abs(np.fft.rfft(err[:, i] - err[:, i].mean())) ** 2 for i in range(2))
        freqs = np.fft.rfftfreq(len(rr), ts_s)
        out[vid] = {
            "tilt_mean_deg": float(tilt.mean()),
            "tilt_max_deg": float(tilt.max()),
            "err_max_m": float(np.linalg.norm(err, axis=1).max()),
            "sway_p2p_m": max(p2p),
            "sway_hz": float(freqs[1 + int(np.argmax(power[1:]))]),
            "rescued_pct": 100.0 * float(np.mean([int(r["qp_rescued"]) for r in rr])),
        }
    return out


def flight_table(scenario_path: Path, profiles: tuple[str, ...]) -> str:
    """Today's MPC flying ``scenario_path`` offline on each profile."""
    shown = scenario_path.relative_to(ROOT) if scenario_path.is_relative_to(ROOT) else scenario_path
    head = (
        f"`{shown}` offline, after its settling time:\n\n"
        "| profile | vehicle | commanded tilt mean / max ° | sway p-p m | sway Hz | max error m "
        "| rescued QPs % |\n| --- | --- | --- | --- | --- | --- | --- |\n"
    )
    rows = []
    for name in profiles:
        sc = load_scenario(scenario_path, [f"vehicle_defaults.profile={name}"])
        with tempfile.TemporaryDirectory() as tmp:
            run_scenario(sc, Path(tmp), record_timing=False, plots=False)
            figs = flight_figures(Path(tmp) / "telemetry.csv", sc.settle_time_s, sc.controller.ts_s)
        for vid, f in figs.items():
            moving = f["sway_p2p_m"] >= 1e-3  # below: no sway, its frequency is noise
            sway = f"{f['sway_p2p_m']:.3f} | {f['sway_hz']:.2f}" if moving else "< 0.001 | -"
            rows.append(
                f"| `{name}` | {vid} | {f['tilt_mean_deg']:.1f} / {f['tilt_max_deg']:.1f} "
                f"| {sway} | {f['err_max_m']:.3f} | {f['rescued_pct']:.0f} |"
            )
    return head + "\n".join(rows) + "\n"


def write_block(path: Path, name: str, text: str) -> None:
    doc = path.read_text(encoding="utf-8")
    start, end = f"<!-- profile_response:{name} -->", f"<!-- /profile_response:{name} -->"
    if start not in doc or end not in doc:
        raise SystemExit(f"{path}: no {start} ... {end} block to replace")
    head, rest = doc.split(start, 1)
    _, tail = rest.split(end, 1)
    path.write_text(f"{head}{start}\n{text}{end}{tail}", encoding="utf-8")


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("what", choices=("steps", "real", "flight", "all"))
    p.add_argument("scenario", nargs="?", default=str(ROOT / "tools/scenarios/paper_fig8.toml"))
    p.add_argument("--profiles", nargs="+", choices=PROFILE_NAMES, default=list(PROFILE_NAMES))
    p.add_argument("--write", default=None, metavar="FILE", help="replace the tables in FILE")
    a = p.parse_args(argv)
    blocks: dict[str, str] = {}
    if a.what in ("steps", "all"):
        blocks["steps"] = steps_table()
    if a.what in ("real", "all"):
        blocks["real"] = real_table()
    if a.what in ("flight", "all"):
        blocks["flight"] = flight_table(Path(a.scenario).resolve(), tuple(a.profiles))
    for name, text in blocks.items():
        print(text)
        if a.write:
            write_block(Path(a.write), name, text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
