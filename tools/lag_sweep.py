"""How much command-to-acceleration lag the paper's MPC tolerates (docs/inner_loop.md).

A point mass whose acceleration follows the agent's command through a first-order lag tau
flies Fig 8's vehicle 2 (1.5 m off its slot at t = 0); printed: the thrust's standard deviation
and the largest tracking error over the last 10 s.

    .venv/bin/python tools/lag_sweep.py [--delta-u-max 0.0]
"""

from __future__ import annotations

import argparse
import dataclasses
from pathlib import Path

import numpy as np

from mavformation.agent import AgentConfig, FormationAgent
from mavformation.config import load_scenario
from mavformation.core.formation import VirtualStructure
from mavformation.core.thrust import input_from_attitude
from mavformation.ports import OwnState

ROOT = Path(__file__).resolve().parent.parent


def fly(tau_s: float, delta_u_max: float, steps: int = 1000) -> tuple[float, float]:
    sc = load_scenario(ROOT / "tools" / "scenarios" / "paper_fig8.toml")
    cfg = dataclasses.replace(sc.controller, delta_u_max_m_s2=delta_u_max)
    v = sc.vehicles[1]
    agent = FormationAgent(AgentConfig(v.vehicle_id, cfg, ()), VirtualStructure(sc.formation))
    pos, vel, acc = np.array(v.start_enu_m, dtype=float), np.zeros(3), np.zeros(3)
    thrust, err = [], []
    h = 0.002
    for k in range(steps):
        sp, rep = agent.step(OwnState(k * cfg.ts_s, pos.copy(), vel.copy(), k), {})
        u = input_from_attitude(sp.thrust_n, sp.q_enu_flu, cfg.mass_kg, cfg.g_m_s2)
        for _ in range(int(round(cfg.ts_s / h))):
            acc = acc + (u - acc) * (h / tau_s) if tau_s > 0 else u
            vel = vel + acc * h
            pos = pos + vel * h
        if k >= steps // 2:
            thrust.append(sp.thrust_n)
            err.append(float(np.linalg.norm(rep.pos_enu_m - rep.ref_enu_m)))
    return float(np.std(thrust)), max(err)


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--delta-u-max", type=float, default=0.0, help="0 = the paper's problem")
    args = ap.parse_args()
    print(f"delta_u_max = {args.delta_u_max} m/s^2 per step")
    print(f"{'tau [ms]':>9} {'thrust std [N]':>15} {'max err [m]':>12}")
    for tau in (0.0, 0.01, 0.02, 0.03, 0.04, 0.05, 0.07):
        std, err = fly(tau, args.delta_u_max)
        print(f"{tau * 1000:>9.0f} {std:>15.3f} {err:>12.4f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
