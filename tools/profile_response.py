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

from mavformation.scenario.load import load_scenario
from mavformation.scenario.offline import run_scenario
from sim_vehicles.physics.airframe import Airframe
from sim_vehicles.physics.inner_loops import Px4InnerLoop
from sim_vehicles.physics.profiles import PROFILE_NAMES, get_profile
from sim_vehicles.physics.step_response import StepFigures, attitude_step, thrust_step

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


# PX4 SIH (release/1.18 @ 6a1c5329, SIH quadx defaults) as measured with
# `tools/real_autopilots.py measure --autopilot px4 --tilt-deg 5|3` (the fits its `table`
# writes into docs/real_autopilots.md, "Inner loops measured"): first-order + delay fits of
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
    from sim_vehicles.physics.profiles import advertised_hover_thrust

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


def _quat_ned_frd_from_rpy(r: float, p: float, y: float) -> tuple[float, float, float, float]:
    cr, sr, cp, sp = math.cos(r / 2), math.sin(r / 2), math.cos(p / 2), math.sin(p / 2)
    cy, sy = math.cos(y / 2), math.sin(y / 2)
    return (
        cr * cp * cy + sr * sp * sy,
        sr * cp * cy - cr * sp * sy,
        cr * sp * cy + sr * cp * sy,
        cr * cp * sy - sr * sp * cy,
    )


def _shifted(t: np.ndarray, t_src: np.ndarray, y_src: np.ndarray, shift_s: float) -> np.ndarray:
    """y_src(t - shift_s), linearly interpolated."""
    return np.interp(t - shift_s, t_src, y_src)


def replay_table(real_json: Path, profiles: tuple[str, ...]) -> str:
    """Replay a real autopilot's recorded commands (tools/real_autopilots.py measure, branch
    sitl: ``record`` = the commanded ENU accelerations at the vehicle times they were sent,
    ``truth`` = the simulator's ground-truth attitude) open loop through each profile, started
    from the truth's attitude and velocity; roll and pitch compared at the truth's times."""
    import json

    from mavformation.core.frames import q_ned_frd_from_q_enu_flu
    from mavformation.core.thrust import attitude_from_input
    from sim_vehicles.physics.attitude_control import AttitudeThrustCmd
    from sim_vehicles.physics.profiles import advertised_hover_thrust
    from sim_vehicles.physics.step_response import roll_deg

    data = json.loads(real_json.read_text())
    rec, truth = data["record"], data["truth"]
    t_rec = np.array(rec["t_s"])
    t_tr = np.array(truth["t_s"])
    rpy = np.array(truth["rpy_rad"])
    vel = np.array(truth["vel_ned_m_s"])
    keep = (t_tr >= t_rec[0]) & (t_tr <= t_rec[-1])
    k0 = int(np.searchsorted(t_tr, t_rec[0]))
    yaw0 = float(rpy[k0, 2])
    heading_enu = math.pi / 2 - yaw0
    out = []
    for name in profiles:
        prof = get_profile(name)
        p = prof.airframe
        from sim_vehicles.physics.fleet import profile_airframe

        a = profile_airframe(name, p, (0.0, 0.0, -10.0), yaw0, ground_z_ned_m=None)
        a._s[6:10] = list(_quat_ned_frd_from_rpy(*(float(v) for v in rpy[k0])))  # noqa: SLF001
        a._s[3:6] = [float(v) for v in vel[k0]]  # noqa: SLF001
        if a.inner_loop is not None:
            a.inner_loop.reset(tuple(a._s[6:10]))  # type: ignore[arg-type]  # noqa: SLF001
        max_thrust = p.mass_kg * p.g_m_s2 / advertised_hover_thrust(prof.gains, p)
        ours = []
        for i in range(len(t_rec) - 1):
            ta = attitude_from_input(rec["u_enu_m_s2"][i], p.mass_kg, p.g_m_s2, heading_enu)
            q = q_ned_frd_from_q_enu_flu(ta.q_enu_flu)
            thrust = min(1.0, ta.thrust_n / max_thrust)
            cmd = AttitudeThrustCmd(tuple(float(v) for v in q), thrust)  # type: ignore[arg-type]
            a.step(cmd, float(t_rec[i + 1] - t_rec[i]))
            s = a.state.q_ned_frd
            w, x, y, z = (float(v) for v in s)
            pitch = math.degrees(math.asin(max(-1.0, min(1.0, 2 * (w * y - z * x)))))
            ours.append((roll_deg((w, x, y, z)), pitch))
        o = np.array(ours)
        tt = t_tr[keep]
        cells = []
        for j in (0, 1):  # roll, pitch
            real = np.degrees(rpy[keep, j])
            e0 = _shifted(tt, t_rec[1:], o[:, j], 0.0) - real
            shifts = np.arange(-0.4, 0.4001, 0.01)
            spread = [float(np.std(_shifted(tt, t_rec[1:], o[:, j], s) - real)) for s in shifts]
            best = float(shifts[int(np.argmin(spread))])
            cells.append(
                f"{math.sqrt(float(np.mean(e0**2))):.2f} | {float(np.std(e0)):.2f} "
                f"| {1000 * best:+.0f}"
            )
        out.append(f"| `{name}` | {' | '.join(cells)} |")
    head = (
        f"Replay of `{real_json.name}` ({len(t_rec)} commands over {t_rec[-1] - t_rec[0]:.0f} s)."
        " Per axis: RMS difference to the real attitude, the same without its mean (the real "
        "vehicle holds its EKF's attitude, whose tilt error is a slowly varying bias), and the "
        "time shift of the profile's response that best matches the real one (+: the profile "
        "is early):\n\n"
        "| profile | roll RMS ° | roll RMS, bias removed ° | roll best shift ms | pitch RMS ° "
        "| pitch RMS, bias removed ° | pitch best shift ms |\n"
        "| --- | --- | --- | --- | --- | --- | --- |\n"
    )
    return head + "\n".join(out) + "\n"


def _px4_roll_p(roll_p: float) -> Airframe:
    """The px4 profile's airframe, hovering, with MC_ROLL_P = MC_PITCH_P = ``roll_p``."""
    prof = get_profile("px4")
    assert prof.gains is not None
    gains = dataclasses.replace(
        prof.gains,
        roll_p_1_s=roll_p,
        pitch_p_1_s=roll_p,
        ekf_tilt_bias_n_m_s2=0.0,
        ekf_tilt_bias_e_m_s2=0.0,
        ekf_tilt_wander_m_s2=0.0,
        ekf_tilt_offset_sd_m_s2=0.0,
    )  # fmt: skip  the control law alone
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
    p.add_argument("what", choices=("steps", "real", "replay", "flight", "all"))
    p.add_argument("scenario", nargs="?", default=str(ROOT / "tools/scenarios/paper_fig8.toml"))
    p.add_argument("--profiles", nargs="+", choices=PROFILE_NAMES, default=list(PROFILE_NAMES))
    p.add_argument(
        "--real-json", nargs="+", default=None, help="replay: real_autopilots.py records"
    )
    p.add_argument("--write", default=None, metavar="FILE", help="replace the tables in FILE")
    a = p.parse_args(argv)
    blocks: dict[str, str] = {}
    if a.what in ("steps", "all"):
        blocks["steps"] = steps_table()
    if a.what in ("real", "all"):
        blocks["real"] = real_table()
    if a.what == "replay":
        if a.real_json is None:
            raise SystemExit("replay needs --real-json FILE (tools/real_autopilots.py measure)")
        blocks["replay"] = "\n".join(replay_table(Path(f), tuple(a.profiles)) for f in a.real_json)
    if a.what in ("flight", "all"):
        blocks["flight"] = flight_table(Path(a.scenario).resolve(), tuple(a.profiles))
    for name, text in blocks.items():
        print(text)
        if a.write:
            write_block(Path(a.write), name, text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
