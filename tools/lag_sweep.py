"""How the MPC flies a vehicle whose inner loop lags (docs/inner_loop.md, docs/mpc.md).

A point mass whose acceleration follows the agent's command after a pure delay of d control
steps and through a first-order lag tau (or, with --second-order ZETA, through a second-order
loop of the same 2 zeta / omega_n = tau, which the MPC's first-order model does not match; and
with --rate-limit-deg-s, a tilt-rate limit g omega_max on the realised lateral acceleration)
flies Fig 8's vehicle 2 alone (1.5 m off its slot at t = 0). The MPC either ignores the inner
loop (the paper's model) or models it (inner_loop_tau_s = tau * --model-tau-ratio,
inner_loop_delay_steps = d). Printed after --settle-s (8 s): mean commanded tilt, sway (largest
peak-to-peak of the tracking error on any axis), largest tracking error, share of rescued QPs,
QP p50 (wall clock, this machine).

    .venv/bin/python tools/lag_sweep.py                      # unaware vs aware, tau and d swept
    .venv/bin/python tools/lag_sweep.py --delta-u-max 0 --model-tau-ratio 1.5 --second-order 0.9
"""

from __future__ import annotations

import argparse
import dataclasses
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from mavformation.agent.control import AgentConfig, FormationAgent
from mavformation.agent.ports import OwnState
from mavformation.core.formation import VirtualStructure
from mavformation.core.thrust import input_from_attitude
from mavformation.scenario.load import load_scenario

ROOT = Path(__file__).resolve().parent.parent
H_S = 0.002  # plant integration step


@dataclass(frozen=True)
class Plant:
    tau_s: tuple[float, float, float]  # first-order lag per ENU axis (or 2 zeta / omega_n)
    delay_steps: int = 0
    zeta: float = 0.0  # > 0: second-order loop with this damping instead of the first-order lag
    rate_limit_deg_s: float = 0.0  # > 0: |d a_xy / dt| <= g omega_max (a tilt-rate limit)


@dataclass(frozen=True)
class Flight:
    tilt_mean_deg: float
    sway_m: float
    max_err_m: float
    rescued: float
    qp_p50_us: float


def fly(plant: Plant, cfg_over: dict[str, object], steps: int, settle_s: float) -> Flight:
    sc = load_scenario(ROOT / "tools" / "scenarios" / "paper_fig8.toml")
    cfg = dataclasses.replace(sc.controller, **cfg_over)  # type: ignore[arg-type]
    v = sc.vehicles[1]
    agent = FormationAgent(AgentConfig(v.vehicle_id, cfg, ()), VirtualStructure(sc.formation))
    pos, vel = np.array(v.start_enu_m, dtype=float), np.zeros(3)
    acc, jerk = np.zeros(3), np.zeros(3)
    buf = [np.zeros(3)] * plant.delay_steps
    tau = np.array(plant.tau_s)
    lag = np.where(tau > 0, -np.expm1(-H_S / np.where(tau > 0, tau, 1.0)), 1.0)
    wn = np.where(tau > 0, 2.0 * plant.zeta / np.where(tau > 0, tau, 1.0), 0.0)
    rate_max = cfg.g_m_s2 * math.radians(plant.rate_limit_deg_s)
    tilt, err, resc, qp = [], [], 0, []
    for k in range(steps):
        sp, rep = agent.step(OwnState(k * cfg.ts_s, pos.copy(), vel.copy(), k), {})
        buf.append(input_from_attitude(sp.thrust_n, sp.q_enu_flu, cfg.mass_kg, cfg.g_m_s2))
        w = buf.pop(0)
        for _ in range(int(round(cfg.ts_s / H_S))):
            if plant.zeta > 0:  # a'' = wn^2 (w - a) - 2 zeta wn a' (semi-implicit Euler)
                jerk = jerk + H_S * (wn**2 * (w - acc) - 2.0 * plant.zeta * wn * jerk)
                new = np.where(tau > 0, acc + H_S * jerk, w)
            else:
                new = acc + (w - acc) * lag
            if rate_max > 0:
                d = new[:2] - acc[:2]
                new[:2] = acc[:2] + np.clip(d, -rate_max * H_S, rate_max * H_S)
            acc = new
            vel = vel + acc * H_S
            pos = pos + vel * H_S
        if k * cfg.ts_s >= settle_s:
            tilt.append(rep.tilt_deg)
            err.append(rep.pos_enu_m - rep.ref_enu_m)
            resc += rep.rescued
            qp.append(rep.solve_time_us)
    e = np.array(err)
    return Flight(
        float(np.mean(tilt)),
        float((e.max(axis=0) - e.min(axis=0)).max()),
        float(np.linalg.norm(e, axis=1).max()),
        resc / len(err),
        float(np.median(qp)),
    )


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--delta-u-max", type=float, default=None, help="m/s^2; default: the config's")
    ap.add_argument("--rho", type=float, default=None)
    ap.add_argument("--taus", type=float, nargs="+", default=[0.0, 0.05, 0.14, 0.26, 0.4])
    ap.add_argument("--delays", type=int, nargs="+", default=[0, 2])
    ap.add_argument("--lateral-only", action="store_true", help="tau on x, y only (z: none)")
    ap.add_argument("--model-tau-ratio", type=float, default=1.0, help="modelled tau / true tau")
    ap.add_argument("--second-order", type=float, default=0.0, metavar="ZETA")
    ap.add_argument("--rate-limit-deg-s", type=float, default=0.0)
    ap.add_argument("--unaware-only", action="store_true")
    ap.add_argument("--aware-only", action="store_true")
    ap.add_argument("--duration-s", type=float, default=20.0)
    ap.add_argument("--settle-s", type=float, default=8.0)
    args = ap.parse_args()
    over: dict[str, object] = {}
    if args.delta_u_max is not None:
        over["delta_u_max_m_s2"] = args.delta_u_max
    if args.rho is not None:
        over["rho"] = args.rho
    steps = int(round(args.duration_s / 0.02))
    print(f"plant: zeta={args.second_order or 'first order'} rate limit={args.rate_limit_deg_s}")
    print(f"controller overrides: {over}; model tau = {args.model_tau_ratio} x true")
    head = ("tau[ms]", "d", "MPC", "tilt[deg]", "sway[m]", "maxerr[m]", "rescued", "QP p50[us]")
    print("{:>8} {:>3} {:>7} {:>10} {:>8} {:>10} {:>8} {:>11}".format(*head))
    modes = (
        ["unaware"] if args.unaware_only else ["aware"] if args.aware_only else ["unaware", "aware"]
    )
    for tau in args.taus:
        t3 = (tau, tau, 0.0 if args.lateral_only else tau)
        for d in args.delays:
            plant = Plant(t3, d, args.second_order, args.rate_limit_deg_s)
            for mode in modes:
                if mode == "aware" and tau == 0 and d == 0:
                    continue
                cfg = dict(over)
                if mode == "aware":
                    cfg["inner_loop_tau_s"] = tuple(t * args.model_tau_ratio for t in t3)
                    cfg["inner_loop_delay_steps"] = d
                f = fly(plant, cfg, steps, args.settle_s)
                print(
                    f"{tau * 1000:>8.0f} {d:>3} {mode:>7} {f.tilt_mean_deg:>10.3f} "
                    f"{f.sway_m:>8.4f} {f.max_err_m:>10.4f} {f.rescued:>8.1%} {f.qp_p50_us:>11.0f}",
                    flush=True,
                )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
