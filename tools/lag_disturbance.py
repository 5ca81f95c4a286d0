"""Issue 10: the paper figures on the `px4` profile with and without the disturbance observer
(mavformation/core/disturbance.py), over several estimator draws, and what bounds the pushed
figures whatever the estimate (docs/mpc.md, "Offset-free: the disturbance observer").

Every case is `--profile px4` (tools/lag_figures.py's metrics), plus each variant's --set items;
a draw moves every start 1 mm further north per draw (the px4 profile seeds each vehicle's
estimator error from its start position in mm; draw 0 is the file's):

    .venv/bin/python tools/lag_disturbance.py --draws 3 --variant 'off (preset)::' \\
        --variant 'T 0.05 s::controller.disturbance_observer_tau_s=0.05' --write docs/mpc.md dob
    .venv/bin/python tools/lag_disturbance.py --noise 0.05 0.1 0.26 --write docs/mpc.md dob_noise
"""

from __future__ import annotations

import argparse
import math
import sys
import tempfile
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from mavformation.core.inner_loop import INNER_LOOP_PRESETS  # noqa: E402
from mavformation.scenario.load import load_scenario, profile_overrides  # noqa: E402
from tools.lag_figures import SCENARIOS, figure_metrics, single_metrics, write_block  # noqa: E402

Case = tuple[str, int, tuple[str, ...]]
COLS = ("err", "sway", "tilt", "fig8", "fig9b", "fig10", "fig11")
HEAD = (
    "| variant | draw | 1 vehicle: max err [cm] (<= 8) | sway p-p [cm] (< 5) | tilt mean [deg] "
    "| Fig 8 err after 15 s [cm] (< 5) | Fig 9(b) min y [m] (>= 3.435) "
    "| Fig 10 1-2 y sep [m] (>= 0.96) | Fig 11 min y sep [m] (>= 0.90) |"
)


def _case(case: Case) -> dict[str, float]:
    _, draw, sets = case
    with tempfile.TemporaryDirectory() as tmp:
        m = single_metrics(list(sets), Path(tmp) / "single", draw)
        m.update(figure_metrics(list(sets), Path(tmp), draw)[1])
    return m


def _row(label: str, draw: str, m: dict[str, float]) -> str:
    cells = (m["err"] * 100, m["sway"] * 100, m["tilt"], m["fig8"] * 100, m["fig9b"],
             m["fig10"], m["fig11"])  # fmt: skip
    fmt = ("{:.2f}", "{:.2f}", "{:.2f}", "{:.2f}", "{:.3f}", "{:.3f}", "{:.3f}")
    body = " | ".join(f.format(c) for f, c in zip(fmt, cells, strict=True))
    return f"| {label} | {draw} | {body} |"


def bounds() -> list[str]:
    """The pushed figures against the lateral authority: a push a_p from rest, countered at the
    full authority a_m only after delta (the preset's lateral tau + delay: no estimate can act
    sooner on this vehicle), travels a_p delta^2 / 2 before and (a_p delta)^2 / (2 (a_m - a_p))
    after: x = a_p a_m delta^2 / (2 (a_m - a_p))."""
    from sim_vehicles.physics.profiles import get_profile

    p = INNER_LOOP_PRESETS["px4"]
    delta = p.tau_s[1] + p.delay_s
    g = get_profile("px4").gains
    assert g is not None
    sd, tc = g.ekf_tilt_wander_m_s2, g.ekf_tilt_wander_time_s
    step = sd * math.sqrt(2 * -math.expm1(-delta / tc))  # Gauss-Markov: std of d(t + delta) - d(t)
    out = [
        f"estimator wander (px4 profile: sd {sd:g} m/s^2, 1/e T_c = {tc:g} s): over delta = "
        f"{delta:.2f} s it changes by sd sqrt(2 (1 - exp(-delta / T_c))) = {step:.3f} m/s^2 "
        "(std): what a perfect, instantaneous d_hat still leaves by the time the vehicle acts",
        "",
    ]
    for name in ("paper_fig9b", "paper_fig10", "paper_fig11"):
        sc = load_scenario(SCENARIOS / f"{name}.toml", [])
        c = sc.controller
        push = sc.disturbances[0]
        m_kg = c.mass_kg
        a_p = abs(push.force_enu_n[1]) / m_kg
        a_m = c.g_m_s2 * math.tan(math.radians(c.phi_max_deg)) * math.cos(math.pi / 8)
        x = a_p * a_m * delta**2 / (2 * (a_m - a_p))
        out.append(
            f"{name}: push {a_p:.3f} m/s^2 = {a_p / a_m:.1%} of the lateral authority "
            f"g tan(phi_max) cos(pi/8) = {a_m:.3f} m/s^2: spare {a_m - a_p:.3f} m/s^2; "
            f"countered only after delta = {delta:.2f} s, the pushed vehicle alone gives way "
            f"x = a_p a_m delta^2 / (2 (a_m - a_p)) = {x:.2f} m"
        )
        out.append("")
    return out


def noise(taus_s: list[float], sigma_m: float) -> list[str]:
    """d_hat's standard deviation [m/s^2] when the reported position carries white noise
    ``sigma_m`` (px4 preset's model, 20 ms samples, 5000 steps after 500 to settle)."""
    from mavformation.core.disturbance import DisturbanceObserver

    p = INNER_LOOP_PRESETS["px4"]
    ts = 0.02
    out = [f"White position noise of {sigma_m * 1000:.2f} mm, the px4 preset's model:", "",
           "| T [s] | d_hat std [m/s^2] |", "| --- | --- |"]  # fmt: skip
    for t in taus_s:
        rng = np.random.default_rng(0)
        obs = DisturbanceObserver(ts, p.tau_s, p.delay_steps(ts), t)
        z = np.zeros(len([a for a in p.tau_s if a > 0]) + 3 * p.delay_steps(ts))
        d = []
        for k in range(5500):
            obs.update(sigma_m * rng.standard_normal(3), np.zeros(3), z, np.zeros(3),
                       ts if k else 0.0)  # fmt: skip
            d.append(obs.estimate_m_s2()[0])
        out.append(f"| {t:g} | {np.std(d[500:]):.4f} |")
    return out


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--draws", type=int, default=3, help="estimator draws per variant")
    ap.add_argument(
        "--noise",
        nargs="+",
        type=float,
        metavar="T_S",
        help="only d_hat's noise at these observer T (with --sigma-m)",
    )
    ap.add_argument("--sigma-m", type=float, default=7e-4, help="white position noise, m")
    ap.add_argument("--variant", action="append", default=[], metavar="LABEL::ITEMS",
                    help="a row label and its --set items, space-separated")  # fmt: skip
    ap.add_argument("--jobs", type=int, default=1, help="cases flown at once")
    ap.add_argument("--write", nargs=2, metavar=("DOC", "BLOCK"))
    args = ap.parse_args()
    if args.noise:
        lines = noise(args.noise, args.sigma_m)
        print("\n".join(lines))
        if args.write:
            write_block(Path(args.write[0]), args.write[1], lines, "tools/lag_disturbance.py")
        return 0
    if not args.variant:
        raise SystemExit("error: --variant: at least one (or --noise)")
    if args.draws < 1:
        raise SystemExit("error: --draws: must be >= 1")
    base = profile_overrides("px4")
    cases: list[Case] = []
    for v in args.variant:
        if "::" not in v:
            raise SystemExit(f"error: --variant {v!r}: must be LABEL::ITEMS")
        label, items = v.split("::", 1)
        sets = (*base, *items.split())
        load_scenario(SCENARIOS / "paper_fig8.toml", sets)  # bad items: the error, here
        cases += [(label, d, sets) for d in range(args.draws)]
    with ProcessPoolExecutor(max_workers=args.jobs) as pool:
        results = list(pool.map(_case, cases))
    lines = [f"every case: {' '.join(base)}", "", HEAD, "|" + " --- |" * 9]
    for (label, draw, _), m in zip(cases, results, strict=True):
        lines.append(_row(label, str(draw), m))
    for v in args.variant:
        label = v.split("::", 1)[0]
        ms = [m for (lab, _, _), m in zip(cases, results, strict=True) if lab == label]
        mean = {k: float(np.mean([m[k] for m in ms])) for k in COLS}
        lines.append(_row(f"**{label}**", "mean", mean))
    lines += ["", *bounds()]
    print("\n".join(lines))
    if args.write:
        write_block(Path(args.write[0]), args.write[1], lines, "tools/lag_disturbance.py")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
