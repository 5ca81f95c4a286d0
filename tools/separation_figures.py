"""The paper's Figs 9(b), 10 and 11 with the paper's rule and with the half-space rule + altitude
first (issue 15), offline; writes docs/separation_figures.md.

    .venv/bin/python tools/separation_figures.py [--out docs/separation_figures.md]

Figures: Fig 9(b) vehicle 2's min y after 6 s (paper >= 3.45 m); Fig 10 the 1-2 y separation
after 6 s (paper >= 1 m) and vehicle 2's largest |z - z_ref| after 6 s (issue: <= 0.2 m); Fig 11
the y separation of every pair (paper >= 0.95 m). QP times are wall clock on this machine.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

import numpy as np

from mavformation.scenario.load import load_scenario
from mavformation.scenario.offline import run_scenario
from mavformation.scenario.report import Track, read_tracks

REPO = Path(__file__).resolve().parents[1]
SC = REPO / "tools" / "scenarios"

# (label, file stem suffix, --set items, figures)
OLD = [  # the half-space files' controller as of 08917bc
    "controller.separation_delta_u_max_m_s2=0",
    "controller.neighbour_prediction=constant_velocity",
    "controller.separation_approach_only=false",
]
ALL = [  # every one of the three on every figure
    "controller.separation_delta_u_max_m_s2=0.4",
    "controller.neighbour_prediction=shared_plan",
    "controller.separation_approach_only=true",
]
CASES: list[tuple[str, str, list[str], tuple[str, ...]]] = [
    ("paper rule (the paper files as they are)", "", [], ("9b", "10", "11")),
    ("paper rule + altitude_band_m = 0.2", "", ["controller.altitude_band_m=0.2"], ("10",)),
    (
        "paper rule + altitude_band_m = 0.2 + constant_velocity",
        "",
        ["controller.altitude_band_m=0.2", "controller.neighbour_prediction=constant_velocity"],
        ("10",),
    ),
    (
        "half-space rule + altitude first as of 08917bc (constant velocity, no ramp)",
        "_halfspace",
        OLD,
        ("9b", "10", "11"),
    ),
    (
        "half-space rule + altitude first (`*_halfspace.toml`: 9(b), 10 ramp at 0.4 m/s^2 while "
        "the rule binds; 11 shared plans + approach only)",
        "_halfspace",
        [],
        ("9b", "10", "11"),
    ),
    (
        "the files, ramp at 0.3 (`controller.separation_delta_u_max_m_s2=0.3`)",
        "_halfspace",
        ["controller.separation_delta_u_max_m_s2=0.3"],
        ("9b", "10"),
    ),
    (
        "Fig 11 as of 08917bc + the ramp at 0.4",
        "_halfspace",
        [*OLD, "controller.separation_delta_u_max_m_s2=0.4"],
        ("11",),
    ),
    (
        "Fig 11 as of 08917bc + shared plans",
        "_halfspace",
        [*OLD, "controller.neighbour_prediction=shared_plan"],
        ("11",),
    ),
    (
        "Fig 11 as of 08917bc + approach only",
        "_halfspace",
        [*OLD, "controller.separation_approach_only=true"],
        ("11",),
    ),
    (
        "Fig 9(b) as of 08917bc, a row at every step (`separation_rows_per_neighbour=80`)",
        "_halfspace",
        [*OLD, "controller.separation_rows_per_neighbour=80"],
        ("9b",),
    ),
    (
        "Fig 9(b) as of 08917bc, the uniform slack (`separation_slack_exponent=0`)",
        "_halfspace",
        [*OLD, "controller.separation_slack_exponent=0"],
        ("9b",),
    ),
    ("all three (ramp 0.4, shared plans, approach only)", "_halfspace", ALL, ("9b", "10", "11")),
    (
        "the files with OSQP (`controller.solver=osqp`)",
        "_halfspace",
        ["controller.solver=osqp"],
        ("10",),
    ),
]


def _after(tr: Track, t0: float) -> np.ndarray:
    return tr.t_s >= t0


def _ysep(a: Track, b: Track, t0: float) -> float:
    n = min(len(a.t_s), len(b.t_s))
    on = a.t_s[:n] >= t0
    return float(np.min(np.abs(a.pos[:n, 1] - b.pos[:n, 1])[on]))


A_MAX_M_S2 = 9.81 * np.tan(np.radians(10.0)) * np.cos(np.pi / 8)  # lateral authority, 1 kg


def ramp_travel_m(push_m_s2: float, du_m_s2: float, lag_s: float, ts_s: float = 0.02) -> float:
    """How far a step push carries a double integrator toward the plane when its command is
    seen one step late and ramps by du per step to the lateral authority (docs/mpc.md,
    "Reaction ramp while the rule binds"); lag_s: a first-order lag on the command (0: none)."""
    y = v = u = ua = 0.0
    low = 0.0
    for k in range(400):
        if k >= 1:
            u = min(u + du_m_s2, A_MAX_M_S2)
        ua += (u - ua) * (ts_s / lag_s if lag_s > 0 else 1.0)
        a = ua - push_m_s2
        y += v * ts_s + 0.5 * a * ts_s * ts_s
        v += a * ts_s
        low = min(low, y)
    return -low


def ramp_table() -> list[str]:
    dus = (0.2, 0.3, 0.4, 0.5)
    out = [
        "| push (m/s^2) | " + " | ".join(f"Δu {d}" for d in dus) + " |",
        "| --- |" + " --- |" * len(dus),
    ]
    for push, what in ((1.4, "Fig 9(b)"), (1.5, "Fig 11's vehicle 3")):
        cells = [
            f"{100 * ramp_travel_m(push, d, 0.0):.1f} cm ({100 * ramp_travel_m(push, d, 0.03):.1f})"
            for d in dus
        ]
        out.append(f"| {push} ({what}) | " + " | ".join(cells) + " |")
    return out


def measure(fig: str, tracks: dict[int, Track]) -> str:
    if fig == "9b":
        v2 = tracks[2]
        return f"{float(v2.pos[_after(v2, 6.0), 1].min()):.4f} m"
    if fig == "10":
        v2 = tracks[2]
        on = _after(v2, 6.0)
        dz = float(np.max(np.abs(v2.pos[on, 2] - v2.ref[on, 2])))
        return f"{_ysep(tracks[1], tracks[2], 6.0):.4f} m; z {dz:.3f} m"
    seps = [_ysep(tracks[i], tracks[j], 0.0) for i, j in ((1, 2), (1, 3), (2, 3))]
    return ", ".join(f"{s:.4f}" for s in seps) + " m"


def qp_times(tracks: dict[int, Track]) -> tuple[float, float]:
    t = np.concatenate([tr.solve_us for tr in tracks.values()])
    t = t[np.isfinite(t)]
    return float(np.percentile(t, 50)), float(np.percentile(t, 99))


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=REPO / "docs" / "separation_figures.md")
    args = ap.parse_args(argv)
    rows = []
    cost = []
    with tempfile.TemporaryDirectory(prefix="sepfig-") as tmp:
        for label, suffix, sets, figs in CASES:
            cells = {}
            for fig in figs:
                name = f"paper_fig{fig}{suffix}"
                sc = load_scenario(SC / f"{name}.toml", sets)
                out = Path(tmp) / f"{name}-{len(rows)}"
                run_scenario(sc, out, plots=False)
                tracks = read_tracks(out / "telemetry.csv")
                cells[fig] = measure(fig, tracks)
                p50, p99 = qp_times(tracks)
                cost.append(
                    f"| {label} | Fig {fig} | {sc.controller.solver} | {p50:.0f} | {p99:.0f} |"
                )
                print(f"{label}: Fig {fig}: {cells[fig]} (QP p50 {p50:.0f} us)", file=sys.stderr)
            row = " | ".join(cells.get(f, "") for f in ("9b", "10", "11"))
            rows.append(f"| {label} | {row} |")
    text = "\n".join(
        [
            "# The paper's figures with the half-space rule and altitude first",
            "",
            "Generated by `.venv/bin/python tools/separation_figures.py` (offline, 6-DOF vehicles;",
            'do not edit by hand). Rules and equations: [mpc.md](mpc.md), "The half-space rule".',
            "",
            "| case | Fig 9(b): vehicle 2 min y (>= 3.45 m) | Fig 10: 1-2 y separation (>= 1 m); "
            "vehicle 2 max abs(z - z_ref) (<= 0.2 m) | Fig 11: 1-2, 1-3, 2-3 y separation "
            "(>= 0.95 m) |",
            "| --- | --- | --- | --- |",
            *rows,
            "",
            "QP solve times (wall clock on this machine, every vehicle and step):",
            "",
            "| case | figure | solver | p50 (us) | p99 (us) |",
            "| --- | --- | --- | --- | --- |",
            *cost,
            "",
            "Travel toward the plane of a step push seen one step late, the counter-acceleration",
            "ramping by Δu per step (m/s^2) to the lateral authority g tan(10 deg) cos(pi/8) (no",
            "lag; in brackets a first-order 30 ms lag for the attitude loop), `ramp_travel_m`:",
            "",
            *ramp_table(),
            "",
        ]
    )
    args.out.write_text(text)
    print(f"wrote {args.out}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
