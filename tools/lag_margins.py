"""Small-signal robustness of the MPC with the inner loop in its model (docs/mpc.md).

Around hover no row of the QP is active, so the MPC is the linear law of (35) unconstrained:
Delta u(k) = -K F (R = 0), K = first block row of (G'G + rho/eta I)^-1 G'. Closed with a true
plant on one axis (x) that may differ from the model (an unmodelled delay of e steps, a wrong
tau, or a second-order loop of the same 2 zeta / omega_n), the loop is one linear map; it is
stable iff its spectral radius is < 1. Printed per modelled tau and rho: the largest unmodelled
delay (steps) and the range of true tau / modelled tau that the loop tolerates, whether a
second-order loop (zeta 0.7 and 0.9) of the same time constant is stable, and (--plants) the
spectral radius against given true first-order + delay plants (stable below 1).

    .venv/bin/python tools/lag_margins.py [--taus 0 0.14 0.26] [--rhos 0.01 0.1 1]
    .venv/bin/python tools/lag_margins.py --taus 0.1 --delay 8 --plants 0.26:0 0.05:11 0.07:11
"""

from __future__ import annotations

import argparse

import numpy as np
import scipy.linalg

from mavformation.core.inner_loop import InnerLoopObserver
from mavformation.core.model import incremental_state, prediction_matrices
from mavformation.core.params import MpcConfig

F64 = np.ndarray


def _plant(ts_s: float, tau_s: float, zeta: float) -> tuple[F64, F64]:
    """One axis [r v (a (a'))], input w, exact ZOH: a double integrator (tau = 0), a first-order
    lag, or (zeta > 0) a'' = wn^2 (w - a) - 2 zeta wn a' with wn = 2 zeta / tau."""
    if tau_s == 0.0:
        A = np.array([[0.0, 1.0], [0.0, 0.0]])
        B = np.array([[0.0], [1.0]])
    elif zeta == 0.0:
        A = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [0.0, 0.0, -1.0 / tau_s]])
        B = np.array([[0.0], [0.0], [1.0 / tau_s]])
    else:
        wn = 2.0 * zeta / tau_s
        A = np.zeros((4, 4))
        A[0, 1] = A[1, 2] = A[2, 3] = 1.0
        A[3, 2], A[3, 3] = -(wn**2), -2.0 * zeta * wn
        B = np.array([[0.0], [0.0], [0.0], [wn**2]])
    n = A.shape[0]
    aug = np.zeros((n + 1, n + 1))
    aug[:n, :n], aug[:n, n:] = A, B
    E = scipy.linalg.expm(aug * ts_s)
    return E[:n, :n], E[:n, n]


def spectral_radius(cfg: MpcConfig, tau_true_s: float, delay_true: int, zeta: float = 0.0) -> float:
    """Spectral radius of the closed loop: true plant (x axis) + the agent's memory."""
    tau_m, d_m = cfg.inner_loop_tau_s, cfg.inner_loop_delay_steps
    G, Phi = prediction_matrices(cfg.ts_s, cfg.horizon_n, cfg.control_horizon_m, tau_m, d_m)
    H = G.T @ G + (cfg.rho / cfg.eta) * np.eye(G.shape[1])
    K = np.linalg.solve(H, G.T)[0]  # x component of Delta u(k) per unit of R - F
    Ap, bp = _plant(cfg.ts_s, tau_true_s, zeta)
    npl = Ap.shape[0]
    obs = InnerLoopObserver(cfg.ts_s, tau_m, d_m)
    nz = obs.size
    # state s = [plant (npl), true delay buffer (delay_true), u_prev, r_prev, v_prev, z, z_prev]
    ns = npl + delay_true + 3 + 2 * nz

    def step(s: F64) -> F64:
        p, buf = s[:npl], s[npl : npl + delay_true]
        u_prev, r_prev, v_prev = s[npl + delay_true : npl + delay_true + 3]
        z = s[npl + delay_true + 3 : npl + delay_true + 3 + nz]
        z_prev = s[npl + delay_true + 3 + nz :]
        e3 = np.zeros(3)
        pos, vel, ppos, pvel = e3.copy(), e3.copy(), e3.copy(), e3.copy()
        pos[0], vel[0], ppos[0], pvel[0] = p[0], p[1], r_prev, v_prev
        xi = incremental_state(pos, vel, ppos, pvel, z - z_prev)
        u = u_prev - float(K @ (Phi @ xi))  # R = 0
        w = buf[0] if delay_true > 0 else u
        p_next = Ap @ p + bp * w
        buf_next = np.concatenate([buf[1:], [u]]) if delay_true > 0 else buf
        z_next = obs._A @ z + obs._B @ np.array([u, 0.0, 0.0])  # noqa: SLF001 (a tool)
        return np.concatenate([p_next, buf_next, [u, p[0], p[1]], z_next, z])

    M = np.column_stack([step(e) for e in np.eye(ns)])
    return float(np.abs(np.linalg.eigvals(M)).max())


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--taus", type=float, nargs="+", default=[0.0, 0.03, 0.14, 0.26])
    ap.add_argument("--rhos", type=float, nargs="+", default=[0.01, 0.03, 0.1, 0.3, 1.0])
    ap.add_argument("--delay", type=int, default=0, help="modelled (and true) delay, steps")
    ap.add_argument(
        "--plants",
        nargs="*",
        default=[],
        metavar="TAU:D",
        help="also print the spectral radius against these true first-order + delay plants",
    )
    args = ap.parse_args()
    plants = [(float(p.split(":")[0]), int(p.split(":")[1])) for p in args.plants]
    ratios = [0.25, 0.5, 0.67, 0.8, 1.25, 1.5, 2.0, 3.0]
    print("tau_model[s] rho   delay margin[steps]  true/model tau stable  2nd order z=0.7 z=0.9")
    for tau in args.taus:
        for rho in args.rhos:
            t3 = (tau, tau, 0.0)
            cfg = MpcConfig(rho=rho, inner_loop_tau_s=t3, inner_loop_delay_steps=args.delay)
            margin = -1
            for e in range(0, 16):
                if spectral_radius(cfg, tau, args.delay + e) >= 1.0:
                    break
                margin = e
            lo = hi = 1.0
            if tau:
                for r in sorted((r for r in ratios if r < 1), reverse=True):
                    if spectral_radius(cfg, tau * r, args.delay) >= 1.0:
                        break
                    lo = r
                for r in sorted(r for r in ratios if r > 1):
                    if spectral_radius(cfg, tau * r, args.delay) >= 1.0:
                        break
                    hi = r
            so = [spectral_radius(cfg, tau, args.delay, z) < 1.0 for z in (0.7, 0.9)] if tau else []
            tail = "".join(f"  true {t:g}+{d}: {spectral_radius(cfg, t, d):.3f}" for t, d in plants)
            print(
                f"{tau:>12.2f} {rho:<6g} {margin:>19d}  {lo:>6g} .. {hi:<6g}        "
                + "  ".join("stable  " if s else "UNSTABLE" for s in so)
                + tail,
                flush=True,
            )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
