"""Where the sway of a PX4 SIH fig8-slot flight comes from: the agent's view split by frequency
beside the two errors of PX4's estimator (EKF2) that reach the loop.

    .venv/bin/python tools/real_autopilots.py sway NAME=RUN_DIR... \
        --out docs/real_autopilots_sway.md

RUN_DIR: a run of ``tools/real_autopilots.py table`` (``fig8_px4sih/telemetry.csv`` and PX4's
log ``fig8_px4sih/px4_0/log/*/*.ulg``; ``fig8_px4/telemetry.csv``, the offline twin on our
``px4`` profile as this checkout has it, when present). After the settle time, per ENU axis of
the flight:

- e: the agent's view, LOCAL_POSITION_NED minus the reference (what the table's sway is);
- n: EKF2's position minus SIH's (vehicle_local_position against its groundtruth): fed back
  by the MPC, whose loop moves the vehicle by n where it can follow and shows n in e where not;
- b: the acceleration EKF2's tilt error leans the true thrust into (vehicle_attitude against
  its groundtruth, as g tan(tilt), true minus estimate: docs/real_autopilots_ekf.md), which the
  agent sees only in its position;
- u: the commanded horizontal acceleration (vehicle_attitude_setpoint, g tan(tilt)).

Band RMS from a Welch spectrum (Hann, 256 samples at 50 Hz). Beside n its second derivative
w^2 n, the acceleration a disturbance estimate made from the position sees of it, to compare
with b in the same band; and b / w^2, the position b alone would move an open loop.
"""

from __future__ import annotations

import csv
import json
from pathlib import Path
from typing import Any

import numpy as np

from tools.real_autopilots_ekf import thrust_acc_ne

FS_HZ = 50.0
BANDS_HZ = ((0.0, 0.2), (0.2, 0.5), (0.5, 1.0), (1.0, 2.0), (2.0, 25.0))
TOPICS = (
    "vehicle_local_position", "vehicle_local_position_groundtruth", "vehicle_attitude",
    "vehicle_attitude_groundtruth", "vehicle_attitude_setpoint",
)  # fmt: skip
MISSION_START_S = 40.0  # tools/real_autopilots.py PX4_MISSION_START_S: t = 0 on PX4's clock


def welch(x: np.ndarray, fs_hz: float, nperseg: int = 256) -> tuple[np.ndarray, np.ndarray]:
    """One-sided power spectral density of ``x`` (mean removed per segment) [unit^2/Hz]."""
    win, acc, k = np.hanning(nperseg), np.zeros(nperseg // 2 + 1), 0
    for i in range(0, len(x) - nperseg + 1, nperseg // 2):
        seg = x[i : i + nperseg]
        acc += np.abs(np.fft.rfft((seg - seg.mean()) * win)) ** 2
        k += 1
    psd = acc / max(k, 1) / (fs_hz * float((win**2).sum()))
    psd[1:-1] *= 2.0
    return np.fft.rfftfreq(nperseg, 1.0 / fs_hz), psd


def bands(x: np.ndarray, power: int = 0) -> list[float]:
    """RMS of ``x`` per band of BANDS_HZ, of (2 pi f)^power x (2: its second derivative,
    -2: its double integral; the 0 Hz bin left out then)."""
    f, p = welch(x, FS_HZ)
    w = 2.0 * np.pi * f
    scale = np.where(w > 0, w, np.inf) ** (2 * power) if power < 0 else w ** (2 * power)
    df = f[1] - f[0]
    return [float(np.sqrt((scale * p)[(f >= a) & (f < b)].sum() * df)) for a, b in BANDS_HZ]


def coherence(x: np.ndarray, y: np.ndarray, nperseg: int = 256) -> tuple[list[float], list[float]]:
    """Per band of BANDS_HZ: the coherence of ``x`` with ``y`` (|sum Sxy|^2 / (sum Sxx sum
    Syy), 1 = x is a linear response to y there) and the RMS gain |x| / |y|."""
    win = np.hanning(nperseg)
    acc_xy = np.zeros(nperseg // 2 + 1, complex)
    acc_xx, acc_yy = np.zeros(nperseg // 2 + 1), np.zeros(nperseg // 2 + 1)
    for i in range(0, len(x) - nperseg + 1, nperseg // 2):
        a = np.fft.rfft((x[i : i + nperseg] - x[i : i + nperseg].mean()) * win)
        b = np.fft.rfft((y[i : i + nperseg] - y[i : i + nperseg].mean()) * win)
        acc_xy += a * np.conj(b)
        acc_xx += np.abs(a) ** 2
        acc_yy += np.abs(b) ** 2
    f = np.fft.rfftfreq(nperseg, 1.0 / FS_HZ)
    coh, gain = [], []
    for lo, hi in BANDS_HZ:
        m = (f >= lo) & (f < hi)
        sxy, sxx, syy = acc_xy[m].sum(), acc_xx[m].sum(), acc_yy[m].sum()
        coh.append(float(abs(sxy) ** 2 / (sxx * syy)))
        gain.append(float(np.sqrt(sxx / syy)))
    return coh, gain


def _telemetry(path: Path, settle_s: float) -> dict[str, np.ndarray]:
    with path.open() as fh:
        rows = [r for r in csv.DictReader(fh) if float(r["t_s"]) >= settle_s]
    t = np.array([float(r["t_s"]) for r in rows])
    e = np.array([[float(r[f"{a}_m"]) - float(r[f"ref_{a}_m"]) for a in "xy"] for r in rows])
    return {"t": t, "e": e}


def _uniform(tel: dict[str, np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    t = np.arange(tel["t"][0], tel["t"][-1], 1.0 / FS_HZ)
    return t, np.column_stack([np.interp(t, tel["t"], tel["e"][:, i]) for i in range(2)])


def flight(run: Path, settle_s: float) -> dict[str, Any]:
    from tools.px4_ulog import ULog

    tel = _telemetry(run / "fig8_px4sih" / "telemetry.csv", settle_s)
    t, e = _uniform(tel)
    logs = sorted((run / "fig8_px4sih").rglob("*.ulg"))
    if not logs:
        return {"error": f"{run}: no PX4 log (*.ulg) under fig8_px4sih"}
    u = ULog(logs[0], TOPICS)
    tp = t + MISSION_START_S

    def at(name: str, key: str, i: int | None = None) -> np.ndarray:
        d = u.topics[name]
        col = d[key] if i is None else d[key][:, i]
        return np.interp(tp, d["timestamp"] / 1e6, col)

    def quat(name: str, key: str) -> np.ndarray:
        q = np.stack([at(name, key, i) for i in range(4)], axis=1)
        return q / np.linalg.norm(q, axis=1, keepdims=True)

    lp, gt = "vehicle_local_position", "vehicle_local_position_groundtruth"
    # ENU x = NED y (east), ENU y = NED x (north)
    n = np.column_stack([at(lp, k) - at(gt, k) for k in ("y", "x")])
    (en, ee), (tn, te) = (
        thrust_acc_ne(quat("vehicle_attitude", "q")),
        thrust_acc_ne(quat("vehicle_attitude_groundtruth", "q")),
    )
    b = np.column_stack([te - ee, tn - en])
    un, ue = thrust_acc_ne(quat("vehicle_attitude_setpoint", "q_d"))
    cmd = np.column_stack([ue, un])
    out: dict[str, Any] = {"seconds": round(float(t[-1] - t[0]), 1)}
    for i, ax in enumerate("xy"):
        true_e = e[:, i] - (n[:, i] - n[:, i].mean())
        out[ax] = {
            "pp_view_m": float(np.ptp(e[:, i])),
            "pp_true_m": float(np.ptp(true_e)),
            "pp_n_m": float(np.ptp(n[:, i])),
            "std_b_m_s2": float(b[:, i].std()),
            "mean_b_m_s2": float(b[:, i].mean()),
            "std_u_m_s2": float(cmd[:, i].std()),
            "view": bands(e[:, i]),
            "n": bands(n[:, i]),
            "n_acc": bands(n[:, i], 2),
            "b": bands(b[:, i]),
            "b_pos": bands(b[:, i], -1),
            "u": bands(cmd[:, i]),
        }
        out[ax]["coh_n"], out[ax]["gain_n"] = coherence(e[:, i], n[:, i])
        out[ax]["coh_b"], _ = coherence(e[:, i], b[:, i])
    twin = run / "fig8_px4" / "telemetry.csv"
    if twin.exists():
        _, et = _uniform(_telemetry(twin, settle_s))
        out["twin"] = {ax: {"pp_view_m": float(np.ptp(et[:, i])), "view": bands(et[:, i])}
                       for i, ax in enumerate("xy")}  # fmt: skip
    return out


FIT_NPERSEG = 512
WHITE_FROM_HZ = 5.0
FIT_BANDS_HZ = ((0.1, 0.2), (0.2, 0.5), (0.5, 1.0), (1.0, 2.0), (2.0, 5.0))


def error_psd_model(
    f_hz: np.ndarray, sd_m_s: float, vel_time_s: float, pos_time_s: float
) -> np.ndarray:
    """PSD [m^2/Hz] of the px4 profile's position error (sim_vehicles/physics/px4_estimator.py):
    dn/dt = w - n / pos_time_s, w a Gauss-Markov velocity error (sd_m_s, vel_time_s)."""
    w = 2.0 * np.pi * f_hz
    tn, tw = pos_time_s, vel_time_s
    return 4.0 * sd_m_s**2 * tw * tn**2 / ((1.0 + (w * tn) ** 2) * (1.0 + (w * tw) ** 2))


def error_sd_model(sd_m_s: float, vel_time_s: float, pos_time_s: float) -> float:
    """Stationary standard deviation of that n: sd sqrt(T_w T_n^2 / (T_w + T_n))."""
    return float(sd_m_s * np.sqrt(vel_time_s * pos_time_s**2 / (vel_time_s + pos_time_s)))


def position_error_fit(runs: list[Path], settle_s: float) -> dict[str, Any]:
    """EKF2's position error n after the settle time, both horizontal axes of every run, pooled:
    its spectrum per band of FIT_BANDS_HZ and its std, and the model above fitted to both (log
    least squares, the std weighted as one band)."""
    from tools.px4_ulog import ULog

    psds, sds, f = [], [], np.zeros(1)
    for run in runs:
        for log in sorted((run / "fig8_px4sih").rglob("*.ulg")):
            u = ULog(log, TOPICS[:2])
            lp, gt = u.topics[TOPICS[0]], u.topics[TOPICS[1]]
            t = np.arange(MISSION_START_S + settle_s, gt["timestamp"][-1] / 1e6 - 1.0, 1 / FS_HZ)
            for k in "xy":
                n = np.interp(t, lp["timestamp"] / 1e6, lp[k]) - np.interp(
                    t, gt["timestamp"] / 1e6, gt[k]
                )
                f, p = welch(n, FS_HZ, FIT_NPERSEG)
                psds.append(p)
                sds.append(float(n.std()))
    psd, df = np.mean(psds, axis=0), f[1] - f[0]
    meas = np.array([psd[(f >= a) & (f < b)].sum() * df for a, b in FIT_BANDS_HZ])
    # Above WHITE_FROM_HZ the Gauss-Markov part is negligible: what is left is a white floor
    # (per sample, std sigma: its one-sided PSD 2 sigma^2 / FS_HZ over 0..FS_HZ / 2).
    hi = f >= WHITE_FROM_HZ
    white_m = float(np.sqrt(psd[hi].sum() * df / (1.0 - 2.0 * WHITE_FROM_HZ / FS_HZ)))
    sd = float(np.sqrt(np.mean(np.square(sds))))
    best: tuple[float, float, float, float] | None = None
    for tw in np.geomspace(0.05, 5.0, 60):
        for tn in np.geomspace(0.2, 20.0, 60):
            unit = error_psd_model(f, 1.0, tw, tn)
            mod = np.array([unit[(f >= a) & (f < b)].sum() * df for a, b in FIT_BANDS_HZ])
            r = np.concatenate([np.log(meas / mod), [2 * np.log(sd / error_sd_model(1, tw, tn))]])
            ls = float(r.mean())
            cost = float(np.mean((r - ls) ** 2))
            if best is None or cost < best[0]:
                best = (cost, float(np.exp(ls / 2)), float(tw), float(tn))
    assert best is not None
    return {"series": len(sds), "seconds": round(len(t) / FS_HZ, 1), "band_rms_m":
            np.sqrt(meas).tolist(), "sd_m": sd, "fit_sd_m_s": best[1], "fit_vel_time_s": best[2],
            "fit_pos_time_s": best[3], "white_m": white_m}  # fmt: skip


def _fit_lines(fit: dict[str, Any]) -> list[str]:
    from sim_vehicles.physics.profiles import Px4Gains

    g = Px4Gains()
    f = np.fft.rfftfreq(FIT_NPERSEG, 1.0 / FS_HZ)  # the measurement's bins
    df = f[1] - f[0]

    def model_bands(sd: float, tw: float, tn: float) -> list[float]:
        p = error_psd_model(f, sd, tw, tn)
        return [float(np.sqrt(p[(f >= a) & (f < b)].sum() * df)) for a, b in FIT_BANDS_HZ]

    fitted = (fit["fit_sd_m_s"], fit["fit_vel_time_s"], fit["fit_pos_time_s"])
    prof = (g.ekf_pos_vel_sd_m_s, g.ekf_pos_vel_time_s, g.ekf_pos_time_s)
    head = " | ".join(f"{a:g}-{b:g} Hz" for a, b in FIT_BANDS_HZ)
    rows = [
        ("measured", fit["band_rms_m"], fit["sd_m"]),
        ("model fitted: velocity error sd {:.3f} m/s, 1/e {:.2f} s; position pull {:.2f} s"
         .format(*fitted), model_bands(*fitted), error_sd_model(*fitted)),
        ("the `px4` profile (`Px4Gains`): {:.3f} m/s, {:.2f} s; {:.2f} s".format(*prof),
         model_bands(*prof), error_sd_model(*prof)),
    ]  # fmt: skip
    out = [
        "",
        f"EKF2's position error n, pooled over {fit['series']} axis-flights (both horizontal "
        f"axes, {fit['seconds']:.0f} s each after the settle time), against the `px4` "
        "profile's model (sim_vehicles/physics/px4_estimator.py: dn/dt = w - n / T_n, w a "
        "Gauss-Markov velocity error), fitted to the band RMS and the std [cm]:",
        "",
        f"| n | {head} | std |",
        "| --- | " + " | ".join("---" for _ in FIT_BANDS_HZ) + " | --- |",
    ]
    for label, vals, sd in rows:
        out.append(f"| {label} | {_band_cells(vals, 100.0, '{:.2f}')} | {100 * sd:.2f} |")
    out += [
        "",
        f"Above {WHITE_FROM_HZ:g} Hz what is left of n is a white floor per 50 Hz sample: "
        f"measured std {1e3 * fit['white_m']:.2f} mm; the profile's "
        f"(`ekf_pos_noise_m`) {1e3 * g.ekf_pos_noise_m:.2f} mm.",
    ]
    return out


def _band_cells(vals: list[float], scale: float, fmt: str) -> str:
    return " | ".join(fmt.format(scale * v) for v in vals)


def render(flights: dict[str, dict[str, Any]], fit: dict[str, Any] | None, cmd: str) -> str:
    head = " | ".join(f"{a:g}-{b:g} Hz" for a, b in BANDS_HZ)
    lines = [
        "# Where the PX4 SIH sway comes from (fig8's slot)",
        "",
        "Generated by `tools/real_autopilots.py sway` (do not edit by hand; "
        "tools/real_autopilots_sway.py says what is measured). This file: "
        f"`tools/real_autopilots.py {cmd}`.",
        "",
        "Per flight and ENU axis (x: along the track at 0.5 m/s, y: across), after the settle "
        "time: peak to peak of the agent's view e (the table's sway), of the true position's "
        "error (e minus EKF2's position error n) and of n; EKF2's tilt error as the "
        "acceleration b it leans the true thrust into, and the commanded acceleration u:",
        "",
        "| flight | axis | e p-p [m] | true p-p [m] | n p-p [m] | b mean [m/s^2] | b std "
        "[m/s^2] | u std [m/s^2] | twin (our `px4`) e p-p [m] |",
        "| --- | --- | --- | --- | --- | --- | --- | --- | --- |",
    ]
    for name, f in flights.items():
        if "error" in f:
            lines.append(f"| {name} | {f['error']} | | | | | | | |")
            continue
        for ax in "xy":
            a = f[ax]
            tw = f"{f['twin'][ax]['pp_view_m']:.3f}" if "twin" in f else "-"
            lines.append(
                f"| {name} | {ax} | {a['pp_view_m']:.3f} | {a['pp_true_m']:.3f} | "
                f"{a['pp_n_m']:.3f} | {a['mean_b_m_s2']:+.3f} | {a['std_b_m_s2']:.3f} | "
                f"{a['std_u_m_s2']:.3f} | {tw} |"
            )
    lines += [
        "",
        "Band RMS along the track (x), per flight: the agent's view e [cm], EKF2's position "
        "error n [cm], its second derivative w^2 n [m/s^2] (what a disturbance estimate from "
        "the position sees of it), the tilt error's acceleration b [m/s^2], b / w^2 [cm] (the "
        "position b alone moves an open loop by), the commanded u [m/s^2], the coherence of e "
        "with n and with b (1: e is a linear response to it in that band) and the gain |e| / |n|, "
        "and the offline twin's e [cm]:",
        "",
        f"| flight | quantity | {head} |",
        "| --- | --- | " + " | ".join("---" for _ in BANDS_HZ) + " |",
    ]
    for name, f in flights.items():
        if "error" in f:
            continue
        a = f["x"]
        rows = [
            ("e [cm]", a["view"], 100.0, "{:.2f}"),
            ("n [cm]", a["n"], 100.0, "{:.2f}"),
            ("w^2 n [m/s^2]", a["n_acc"], 1.0, "{:.3f}"),
            ("b [m/s^2]", a["b"], 1.0, "{:.3f}"),
            ("b / w^2 [cm]", a["b_pos"], 100.0, "{:.2f}"),
            ("u [m/s^2]", a["u"], 1.0, "{:.3f}"),
            ("coherence of e with n", a["coh_n"], 1.0, "{:.2f}"),
            ("gain e / n", a["gain_n"], 1.0, "{:.2f}"),
            ("coherence of e with b", a["coh_b"], 1.0, "{:.2f}"),
        ]
        if "twin" in f:
            rows.append(("twin e [cm]", f["twin"]["x"]["view"], 100.0, "{:.2f}"))
        for label, vals, scale, fmt in rows:
            lines.append(f"| {name} | {label} | {_band_cells(vals, scale, fmt)} |")
    lines += [
        "",
        "Reading it: in the lowest band e is coherent with b (the tilt error's wander, which the "
        "loop answers one inner-loop delay late) and n is large but does not reach e (the loop "
        "follows it: it moves the true vehicle, the true p-p column). From 0.5 Hz up e is "
        "coherent with n and larger than it: the loop's crossover, which the inner loop's delay "
        "holds below 0.5 Hz, amplifies EKF2's position error there, while b in those bands "
        "moves an open loop by a fraction of it. The commanded u is largest in the same bands. "
        "A slower loop or estimate leaves more of b, a faster one amplifies more of n: the sway "
        "is what EKF2's two errors leave through a loop that the inner loop's delay keeps slow.",
    ]
    if fit is not None:
        lines += _fit_lines(fit)
    lines.append("")
    return "\n".join(lines)


def main(items: list[str], out: str | None, json_out: str | None, cmd: str) -> int:
    from mavformation.scenario.load import load_scenario

    settle = load_scenario(Path(__file__).resolve().parent / "scenarios" / "paper_fig8.toml",
                           []).settle_time_s  # fmt: skip
    flights, runs = {}, []
    for item in items:
        name, _, path = item.rpartition("=")
        runs.append(Path(path))
        flights[name or Path(path).name] = flight(Path(path), settle)
    fit = position_error_fit(runs, settle)
    text = render(flights, fit, cmd)
    if json_out:
        doc = {"cmd": cmd, "flights": flights, "fit": fit}
        Path(json_out).write_text(json.dumps(doc, indent=1) + "\n")
    if out:
        Path(out).write_text(text)
    print(text)
    return 0
