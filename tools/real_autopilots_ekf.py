"""EKF2's tilt error on PX4 SIH from the flights' own logs: the numbers behind the `px4`
profile's estimator model (sim_vehicles/physics/px4_estimator.py).

    .venv/bin/python tools/real_autopilots.py ekf RUN_DIR... --out docs/real_autopilots_ekf.md

Every ``*.ulg`` under the given directories (PX4 SITL writes one per instance, under
``px4_<i>/log/``, in the run directories of ``tools/real_autopilots.py table`` and ``swarm``).
Per vehicle-flight, while airborne (SIH's true height > 1 m, from 5 s after reaching it):
vehicle_attitude (EKF2) against vehicle_attitude_groundtruth (SIH), both on PX4's clock, as the
acceleration g tan(tilt) that the thrust direction gives, north and east: PX4 holds its estimate,
so the true thrust leans by minus that error. Then the pooled statistics the profile carries: the
mean over flights, the spread of the per-flight means (a constant per vehicle and flight), the
wander about each flight's mean and its 1/e correlation time.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np

G_M_S2 = 9.81
TOPICS = ("vehicle_attitude", "vehicle_attitude_groundtruth", "vehicle_local_position_groundtruth")
WINDS = ("SIH_WIND_N", "SIH_WIND_E")


def thrust_acc_ne(q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Horizontal acceleration g tan(tilt) of the body's -z axis, north and east (q: w x y z,
    NED <- FRD, shape (n, 4))."""
    w, x, y, z = q.T
    zx, zy, zz = 2 * (x * z + w * y), 2 * (y * z - w * x), 1 - 2 * (x * x + y * y)
    return -G_M_S2 * zx / zz, -G_M_S2 * zy / zz


def corr_time_s(x: np.ndarray, dt_s: float) -> float:
    """1/e time of the autocorrelation of ``x`` (mean removed) [s]."""
    x = x - x.mean()
    n = len(x)
    f = np.fft.rfft(x, 2 * n)
    ac = np.fft.irfft(f * np.conj(f))[:n]
    ac /= ac[0]
    below = np.nonzero(ac < np.exp(-1.0))[0]
    return float(below[0] * dt_s) if len(below) else float("nan")


def flight(path: Path) -> dict[str, Any]:
    from tools.px4_ulog import ULog

    u = ULog(path, TOPICS)
    att, tru = u.topics.get("vehicle_attitude"), u.topics.get("vehicle_attitude_groundtruth")
    pos = u.topics.get("vehicle_local_position_groundtruth")
    if att is None or tru is None or pos is None:
        return {"error": "no EKF2/ground-truth attitude in the log (not an SIH flight?)"}
    dt = 0.02
    t_air = pos["timestamp"][pos["z"] < -1.0] / 1e6
    if len(t_air) == 0:
        return {"error": "never airborne"}
    t = np.arange(t_air[0] + 5.0, t_air[-1], dt)
    z = np.interp(t, pos["timestamp"] / 1e6, pos["z"])
    t = t[z < -1.0]
    if len(t) < 250:
        return {"error": f"airborne for {len(t) * dt:.1f} s only"}

    def at(data: np.ndarray) -> np.ndarray:
        ts = data["timestamp"] / 1e6
        q = np.stack([np.interp(t, ts, data["q"][:, i]) for i in range(4)], axis=1)
        return q / np.linalg.norm(q, axis=1, keepdims=True)

    (en, ee), (tn, te) = thrust_acc_ne(at(att)), thrust_acc_ne(at(tru))
    err = {"N": en - tn, "E": ee - te}
    wind = any(name in WINDS and v != 0.0 for _, name, v in u.param_changes)
    out: dict[str, Any] = {"seconds": round(len(t) * dt, 1), "wind": wind}
    for ax, e in err.items():
        out[f"mean_{ax}"] = float(e.mean())
        out[f"std_{ax}"] = float(e.std())
        out[f"corr_s_{ax}"] = corr_time_s(e, dt)
    return out


def collect(dirs: list[str]) -> dict[str, dict[str, Any]]:
    """{label: flight()} for every ``*.ulg`` under ``dirs`` (label: the path below the dir)."""
    out = {}
    for d in dirs:
        base = Path(d)
        for f in sorted(base.rglob("*.ulg")):
            parts = f.relative_to(base).parts  # [CASE/]px4_<i>/log/DATE/x.ulg
            head = parts[: parts.index("log")] if "log" in parts else parts[:-1]
            label = "/".join((base.name, *head))
            out[label] = flight(f)
    return out


def pooled(flights: dict[str, dict[str, Any]]) -> dict[str, float]:
    ok = [f for f in flights.values() if "error" not in f]
    out: dict[str, float] = {"flights": float(len(ok))}
    for ax in "NE":
        means = np.array([f[f"mean_{ax}"] for f in ok])
        out[f"mean_{ax}"] = float(means.mean())
        out[f"means_sd_{ax}"] = float(means.std(ddof=1))
        out[f"wander_sd_{ax}"] = float(np.sqrt(np.mean([f[f"std_{ax}"] ** 2 for f in ok])))
        out[f"corr_s_{ax}"] = float(np.nanmedian([f[f"corr_s_{ax}"] for f in ok]))
        # A flight's mean of a Gauss-Markov wander (std s, time T) over L seconds scatters by
        # Var = 2 s^2 (T/L) (1 - (T/L)(1 - e^(-L/T))): that part of the means' spread is the
        # wander's; the rest is each vehicle-flight's own constant.
        s2, tc = out[f"wander_sd_{ax}"] ** 2, out[f"corr_s_{ax}"]
        var_w = np.mean([2 * s2 * (tc / f["seconds"]) * (1 - tc / f["seconds"]
                         * (1 - np.exp(-f["seconds"] / tc))) for f in ok])  # fmt: skip
        out[f"wander_in_means_sd_{ax}"] = float(np.sqrt(var_w))
        out[f"offset_sd_{ax}"] = float(np.sqrt(max(0.0, out[f"means_sd_{ax}"] ** 2 - var_w)))
    return out


def render(flights: dict[str, dict[str, Any]], cmd: str) -> str:
    from sim_vehicles.physics.profiles import Px4Gains

    p, g = pooled(flights), Px4Gains()
    lines = [
        "# EKF2's tilt error on PX4 SIH (the `px4` profile's estimator model)",
        "",
        "Generated by `tools/real_autopilots.py ekf` (do not edit by hand; "
        "tools/real_autopilots_ekf.py says what is measured). This file: "
        f"`tools/real_autopilots.py {cmd}`.",
        "",
        "PX4 holds its *estimated* attitude, so where EKF2's tilt is off the truth the true "
        "thrust leans the other way: an acceleration the agent does not see. Per vehicle-flight "
        "(PX4's own log: vehicle_attitude against SIH's vehicle_attitude_groundtruth, while "
        "airborne), as g tan(tilt) [m/s^2], north and east:",
        "",
        "| flight | wind (a push) | airborne s | N mean | N std | N 1/e s | E mean | E std "
        "| E 1/e s |",
        "| --- | --- | --- | --- | --- | --- | --- | --- | --- |",
    ]
    for name, f in flights.items():
        if "error" in f:
            lines.append(f"| {name} | {f['error']} | | | | | | | |")
            continue
        lines.append(
            f"| {name} | {'yes' if f['wind'] else 'no'} | {f['seconds']:.0f} | "
            + " | ".join(
                f"{f[f'mean_{a}']:+.3f} | {f[f'std_{a}']:.3f} | {f[f'corr_s_{a}']:.1f}"
                for a in "NE"
            )  # fmt: skip
            + " |"
        )
    lines += [
        "",
        f"Pooled over {p['flights']:.0f} vehicle-flights, beside what the `px4` profile "
        "carries (`Px4Gains`):",
        "",
        "| quantity [m/s^2, s] | N measured | E measured | profile N | profile E |",
        "| --- | --- | --- | --- | --- |",
        f"| mean over flights | {p['mean_N']:+.3f} | {p['mean_E']:+.3f} | "
        f"{g.ekf_tilt_bias_n_m_s2:+.3f} | {g.ekf_tilt_bias_e_m_s2:+.3f} |",
        f"| spread of the per-flight means (std) | {p['means_sd_N']:.3f} | "
        f"{p['means_sd_E']:.3f} | | |",
        f"| of it, the wander's own sampling over a flight | {p['wander_in_means_sd_N']:.3f} | "
        f"{p['wander_in_means_sd_E']:.3f} | | |",
        f"| the rest: each vehicle-flight's constant offset (std) | {p['offset_sd_N']:.3f} | "
        f"{p['offset_sd_E']:.3f} | {g.ekf_tilt_offset_sd_m_s2:.3f} | "
        f"{g.ekf_tilt_offset_sd_m_s2:.3f} |",
        f"| wander about a flight's mean (RMS of the std) | {p['wander_sd_N']:.3f} | "
        f"{p['wander_sd_E']:.3f} | {g.ekf_tilt_wander_m_s2:.3f} | {g.ekf_tilt_wander_m_s2:.3f} |",
        f"| its 1/e correlation time (median) | {p['corr_s_N']:.1f} | {p['corr_s_E']:.1f} | "
        f"{g.ekf_tilt_wander_time_s:.1f} | {g.ekf_tilt_wander_time_s:.1f} |",
        "",
        "The profile draws each vehicle's constant offset once from its seed (its start "
        "position), so one offline run is one draw per vehicle, as one SIH flight is.",
        "",
    ]
    return "\n".join(lines)


def main(dirs: list[str], out: str | None, json_out: str | None, cmd: str) -> int:
    flights = collect(dirs)
    text = render(flights, cmd)
    if json_out:
        Path(json_out).write_text(json.dumps(flights, indent=1) + "\n")
    if out:
        Path(out).write_text(text)
    print(text)
    return 0
