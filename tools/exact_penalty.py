"""The half-space rows' multipliers against the derived slack weight (docs/mpc.md, "Exact
penalty of the half-space rows"), read from DAQP's duals on the QP itself:

    .venv/bin/python tools/exact_penalty.py --out docs/avoidance_exact_penalty.md
"""

from __future__ import annotations

import argparse
from pathlib import Path

from mavformation.core.params import MpcConfig
from mavformation.core.separation_exact import around, blocked

HEADER = """# The half-space rows' multipliers against the derived slack weight

Written by `.venv/bin/python tools/exact_penalty.py --out docs/avoidance_exact_penalty.md`
(derivation: docs/mpc.md, "Exact penalty of the half-space rows"). A vehicle at rest at
[0, 0, 2], held at its neighbours' planes (D = [1, 1, 0], neighbours 1 m away), its reference
e metres along +x over the horizon. Lambda_j: the multiplier sum of neighbour j's rows (DAQP's
duals, the hard problem); sum c_s lambda_s: what the slack carries, its rows' multipliers
weighted by the slack's share c_s = (s/N)^2 of each row (the default
`separation_slack_exponent = 2`; with 0 it is Lambda_j); derived weight: max(1e3, 4 eta N e);
sigma: the slack of the soft optimum with the MPC's 1e3 (exponent 0 and 2) and with the derived
weight (exponent 2).

"""


def table() -> list[str]:
    base = MpcConfig(altitude_band_m=0.2, slack_weight_per_m=1e9)
    cases = {
        "one neighbour": [[1.0, 0.0, 2.0]],
        "two in a column": [[1.0, 0.0, 2.0], [2.0, 0.0, 2.0]],
        "wedge +-30 deg": around(30.0),
        "wedge +-60 deg": around(60.0),
        "wedge +-75 deg": around(75.0),
    }
    n = base.horizon_n
    out = []
    out.append("| case | e (m) | Lambda_j (per m) | Lambda_j / (2 eta N e) | sum c_s lambda_s "
          "| derived weight | sigma at 1e3, p = 0 (m) | sigma at 1e3 (m) "
          "| sigma derived (m) |")  # fmt: skip
    out.append("| --- | --- | --- | --- | --- | --- | --- | --- | --- |")
    uniform = MpcConfig(altitude_band_m=0.2, separation_slack_exponent=0.0)
    for name, nbs in cases.items():
        for e in (2.0, 6.0, 18.0):
            hard = blocked(base, e, nbs, derived=False)
            soft0 = blocked(uniform, e, nbs, derived=False)
            soft = blocked(MpcConfig(altitude_band_m=0.2), e, nbs, derived=False)
            der = blocked(MpcConfig(altitude_band_m=0.2), e, nbs, derived=True)
            lam = ", ".join(f"{v:.0f}" for v in hard.multiplier_per_neighbour)
            ratio = ", ".join(
                f"{v / (2 * base.eta * n * e):.3f}" for v in hard.multiplier_per_neighbour
            )
            carried = ", ".join(f"{v:.0f}" for v in hard.slack_multiplier_per_neighbour)
            out.append(f"| {name} | {e:g} | {lam} | {ratio} | {carried} | {der.weight_per_m:.0f} "
                  f"| {soft0.slack_m.max():.4f} | {soft.slack_m.max():.4f} "
                  f"| {der.slack_m.max():.4f} |")  # fmt: skip
    for label, cfg in (
        ("rho = 0.3", MpcConfig(altitude_band_m=0.2, slack_weight_per_m=1e9, rho=0.3)),
        ("px4 preset", MpcConfig(altitude_band_m=0.2, slack_weight_per_m=1e9, rho=0.3,
                                 inner_loop_tau_s=(0.12, 0.12, 0.05), inner_loop_delay_steps=7)),
    ):  # fmt: skip
        b = blocked(cfg, 6.0, cases["one neighbour"], derived=False)
        v = b.multiplier_per_neighbour[0]
        c = b.slack_multiplier_per_neighbour[0]
        out.append(
            f"| one neighbour, {label} | 6 | {v:.0f} | {v / (2 * n * 6.0):.3f} | {c:.0f} | | | | |"
        )
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--out", type=Path, help="write the page here (else print the table)")
    args = ap.parse_args()
    lines = table()
    if args.out is None:
        print("\n".join(lines))
    else:
        args.out.write_text(HEADER + "\n".join(lines) + "\n")


if __name__ == "__main__":
    main()
