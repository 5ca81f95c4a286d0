"""Are our profiles honest? A PX4 SIH flight beside its offline twin on our `px4` profile (or an
ArduCopter SITL flight beside its twin on our `arducopter` profile: ``=arducopter``).

    .venv/bin/python tools/real_autopilots.py compare NAME=RUN_DIR=SCENARIO.toml[=PROFILE] ... \\
        --out docs/real_autopilots_compare.md

The twin flies the very scenario file the SIH flight flew (same start, same MPC preset, same
disturbances; a push is SIH wind there and a force here, which is the same force on SIH's linear
drag: -KDV (v + w) = -KDV v + F), on our `px4` vehicles (``vehicle_defaults.profile``), through
the offline runner. Per vehicle, after the settle time: the RMS of the error |p - ref| of each,
the RMS of the difference of the two error traces (issue 10's "within 3 cm RMS"), the RMS of the
difference of the positions themselves, and the figure's own metrics side by side. Both are the
agent's view (the vehicle's reported position against its reference).
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np

PROFILE_SET = 'vehicle_defaults.profile="px4"'


def _position_rms_difference(a: dict[str, np.ndarray], b: dict[str, np.ndarray],
                             from_s: float) -> float:  # fmt: skip
    t = a["t_s"][(a["t_s"] >= from_s) & (a["t_s"] <= min(a["t_s"][-1], b["t_s"][-1]))]
    d = [np.interp(t, a["t_s"], a[f"{k}_m"]) - np.interp(t, b["t_s"], b[f"{k}_m"]) for k in "xyz"]
    return float(np.sqrt(np.mean(np.sum(np.square(d), axis=0))))


def _independent(a: dict[str, np.ndarray], b: dict[str, np.ndarray], from_s: float) -> float:
    """RMS difference of two error traces that are independent draws with these traces' own
    statistics: E[(e_a - e_b)^2] = var e_a + var e_b + (mean e_a - mean e_b)^2."""
    from tools.real_autopilots_cases import error_trace

    (ta, ea), (tb, eb) = error_trace(a), error_trace(b)
    ea, eb = ea[ta >= from_s], eb[tb >= from_s]
    return float(np.sqrt(ea.var() + eb.var() + (ea.mean() - eb.mean()) ** 2))


def drawn_tilt_error(scenario: Any) -> dict[int, tuple[float, float]]:
    """Each vehicle's constant estimator tilt error on our `px4` profile (mean + its drawn
    offset, north and east [m/s^2]): the draw the offline twin flies."""
    from mavformation.core.frames import enu_to_ned
    from sim_vehicles.physics.fleet import estimator_seed
    from sim_vehicles.physics.profiles import Px4Gains
    from sim_vehicles.physics.px4_estimator import TiltBias

    g = Px4Gains()
    out = {}
    for v in scenario.vehicles:
        tb = TiltBias(estimator_seed(enu_to_ned(v.start_enu_m)))
        out[v.vehicle_id] = tb.n_e_m_s2(g.ekf_tilt_bias_n_m_s2, g.ekf_tilt_bias_e_m_s2,
                                        g.ekf_tilt_offset_sd_m_s2)  # fmt: skip
    return out


def sih_tilt_error(run: Path, ids: list[int]) -> dict[int, tuple[float, float]]:
    """Each SIH vehicle's mean EKF2 tilt error in the flight (its PX4 log: real_autopilots_ekf);
    ``px4_<i>`` is instance i (table) or vehicle i (swarm, which numbers from 1)."""
    from tools.real_autopilots_ekf import flight

    dirs = sorted(run.glob("px4_*/log"))
    zero_based = any(d.parent.name == "px4_0" for d in dirs)
    out = {}
    for d in dirs:
        i = int(d.parent.name.split("_")[1])
        vid = ids[i] if zero_based and i < len(ids) else i
        logs = sorted(d.rglob("*.ulg"))
        f = flight(logs[-1]) if logs else {"error": "no log"}
        if "error" not in f:
            out[vid] = (f["mean_N"], f["mean_E"])
    return out


def compare(
    name: str, sih_run: Path, scenario: Path, runs: Path, profile: str = "px4"
) -> dict[str, Any]:
    from mavformation.scenario.load import load_scenario
    from tools import real_autopilots_cases as cases

    sc = load_scenario(scenario, [])
    settle = sc.settle_time_s
    slug = "".join(c if c.isalnum() else "_" for c in name)
    prof_set = f'vehicle_defaults.profile="{profile}"'
    twin = cases.fly_offline(scenario, runs / f"twin_{slug}", [prof_set])
    b = cases.read_telemetry(sih_run / "telemetry.csv")
    drawn = drawn_tilt_error(sc) if profile == "px4" else {}
    real = sih_tilt_error(sih_run, [v.vehicle_id for v in sc.vehicles]) if drawn else {}
    out: dict[str, Any] = {"scenario": scenario.name, "settle_s": settle}
    twins = {"drawn": cases.read_telemetry(twin)}
    if real and set(real) >= {v.vehicle_id for v in sc.vehicles}:
        twins["sih_estimator"] = cases.read_telemetry(
            conditioned_twin(scenario, real, runs / f"twin_{slug}_estimator")
        )
    for kind, a in twins.items():
        out[kind] = _rows(sc, a, b, drawn if kind == "drawn" else real, real)
    return out


def conditioned_twin(scenario: Path, tilt: dict[int, tuple[float, float]], out: Path) -> Path:
    """The twin with each vehicle's constant estimator tilt error set to the SIH flight's own
    (its wander still the profile's): given the same estimator error, do the dynamics agree?"""
    from mavformation.scenario.load import load_scenario
    from mavformation.scenario.offline import run_scenario

    sc = load_scenario(scenario, [PROFILE_SET])
    run_scenario(sc, out, record_timing=True, plots=False, estimator_tilt_ne_m_s2=tilt)
    return out / "telemetry.csv"


def _rows(sc: Any, a: dict[int, dict[str, np.ndarray]], b: dict[int, dict[str, np.ndarray]],
          tilt_a: dict[int, tuple[float, float]], tilt_b: dict[int, tuple[float, float]]
          ) -> dict[str, Any]:  # fmt: skip
    from tools import real_autopilots_cases as cases

    settle = sc.settle_time_s
    rows: dict[str, Any] = {}
    for vid in sorted(b):
        if vid not in a:
            continue
        rows[str(vid)] = {
            "tilt_error_profile_m_s2": tilt_a.get(vid),
            "tilt_error_sih_m_s2": tilt_b.get(vid),
            "rms_error_profile_m": cases.rms_error(a[vid], settle),
            "rms_error_sih_m": cases.rms_error(b[vid], settle),
            "rms_error_difference_m": cases.rms_difference(a[vid], b[vid], settle),
            "rms_position_difference_m": _position_rms_difference(a[vid], b[vid], settle),
            "independent_draws_m": _independent(a[vid], b[vid], settle),
        }
    out: dict[str, Any] = {"vehicles": rows}
    rules = [c.active_from_s for v in sc.vehicles for c in v.collision]
    if rules and {1, 2} <= set(a) & set(b):
        out["fig10"] = {"profile": cases.fig10_metrics(a, min(rules)),
                        "sih": cases.fig10_metrics(b, min(rules))}  # fmt: skip
    else:
        out["slot"] = {"profile": cases.slot_metrics(a[min(a)], settle),
                       "sih": cases.slot_metrics(b[min(b)], settle)}  # fmt: skip
    return out


def _ne(v: Any) -> str:
    return "-" if v is None else f"{v[0]:+.2f}, {v[1]:+.2f}"


TWINS = (
    ("drawn", "the profile's own estimator draw"),
    ("sih_estimator", "the SIH flight's estimator constants"),
)


def render(results: dict[str, dict[str, Any]], cmd: str, load: str) -> str:
    lines = [
        "# Our profiles beside PX4 SIH and ArduCopter SITL, flight by flight",
        "",
        "Generated by `tools/real_autopilots.py compare` (do not edit by hand; "
        "tools/real_autopilots_compare.py says what is compared). This file: "
        f"`tools/real_autopilots.py {cmd}`. {load}",
        "",
        "Each PX4 SIH flight (flown by `tools/real_autopilots.py table` or `swarm`; the flights' "
        "own load is in those documents) beside two offline twins: the same scenario file on "
        "our `px4` vehicles, (a) with the profile's own draw of the estimator's tilt error, "
        "(b) with each vehicle's constant tilt error set to the one EKF2 had in that SIH "
        "flight (its PX4 log; [real_autopilots_ekf.md](real_autopilots_ekf.md)), the "
        "profile's wander kept. An ArduCopter SITL flight has one twin, on our `arducopter` "
        "profile (its estimator is not modelled). After the settle time, per vehicle, RMS "
        "[m]; issue 10's target is the error traces within 0.03 m RMS:",
        "",
        "| flight | twin | vehicle | RMS of \\|p - ref\\|, profile | the same, PX4 SIH | RMS "
        "of the difference of the two error traces (< 0.03) | the same expected of two "
        "independent draws with these statistics | RMS of the position difference | "
        "estimator tilt error N, E [m/s^2]: twin / PX4 SIH flight mean |",
        "| --- | --- | --- | --- | --- | --- | --- | --- | --- |",
    ]
    for name, r in results.items():
        if "error" in r:
            lines.append(f"| {name} | failed: {r['error']} | | | | | | | |")
            continue
        for kind, label in TWINS:
            for vid, v in r.get(kind, {}).get("vehicles", {}).items():
                lines.append(f"| {name} | {label} | {vid} | {v['rms_error_profile_m']:.3f} | "
                             f"{v['rms_error_sih_m']:.3f} | {v['rms_error_difference_m']:.3f} | "
                             f"{v['independent_draws_m']:.3f} | "
                             f"{v['rms_position_difference_m']:.3f} | "
                             f"{_ne(v['tilt_error_profile_m_s2'])} / "
                             f"{_ne(v['tilt_error_sih_m_s2'])} |")  # fmt: skip
    lines += ["", "The figures' own metrics, twins against PX4 SIH:", "",
              "| flight | metric | twin (a): profile's draw | twin (b): SIH's estimator "
              "constants | PX4 SIH |", "| --- | --- | --- | --- | --- |"]  # fmt: skip
    for name, r in results.items():
        if "error" in r:
            continue
        a, b = r["drawn"], r.get("sih_estimator", {})
        for key in ("slot", "fig10"):
            if key not in a:
                continue
            for m, v in a[key]["profile"].items():
                if m == "n_steps":
                    continue
                vb = b.get(key, {}).get("profile", {}).get(m)
                lines.append(
                    f"| {name} | {m} | {v:.3f} | "
                    f"{'-' if vb is None else f'{vb:.3f}'} | {a[key]['sih'][m]:.3f} |"
                )
    lines += [
        "",
        "Reading it: the `px4` profile's estimator error is random (a constant per vehicle and "
        "a wander, as measured on PX4 SIH), and so is EKF2's. Two honest flights are two "
        "independent draws of it: where it drives the error, the expected square of the "
        "traces' difference is the sum of their two variances plus the square of the "
        "difference of their means, however alike their statistics (the column beside it). A "
        "difference near that column says the traces differ as much as independent draws do; "
        "twin (b) removes the constant part of the draw, so what remains between it and the "
        "flight is the wander (still independent) and any difference of dynamics.",
        "",
    ]
    return "\n".join(lines)


def main(items: list[str], runs: Path, out: str | None, cmd: str) -> int:
    import os

    results: dict[str, dict[str, Any]] = {}
    for item in items:
        name, sih, rest = item.split("=", 2)
        scen, _, profile = rest.partition("=")
        try:
            results[name] = compare(name, Path(sih), Path(scen), runs, profile or "px4")
        except Exception as exc:  # a failed twin is a row that says why
            results[name] = {"error": f"{type(exc).__name__}: {exc}"}
    load = f"Offline twins (simulated clock): load {os.getloadavg()[0]:.1f} does not change them."
    text = render(results, cmd, load)
    (runs / "compare.json").write_text(json.dumps(results, indent=1, default=float) + "\n")
    if out:
        Path(out).write_text(text)
    print(text)
    return 0
