"""Issue 10's targets for the lag-aware MPC on the offline runner's 6-DOF vehicle (docs/mpc.md).

Every case is flown offline (mavformation.scenario.offline.run_scenario) with the plant and
controller settings given as scenario --set items:
- "single": paper_fig8's vehicle 2 alone (1.5 m off its slot at t = 0); after 8 s: mean
  commanded tilt, sway (largest peak-to-peak tracking error on any axis), largest tracking
  error, share of rescued QPs, QP p50 (wall clock, this machine);
- Figs 8, 9(b), 10, 11 with the checks and tolerances of tests/test_paper_figures.py.

    .venv/bin/python tools/lag_figures.py --plant vehicle_defaults.att_natural_freq_rad_s=12.4 \
        vehicle_defaults.att_damping=1.77 --controller 'controller.inner_loop="px4"'
"""

from __future__ import annotations

import argparse
import csv
import dataclasses
import tempfile
from pathlib import Path

import numpy as np

from mavformation.core.params import Formation
from mavformation.scenario.load import load_scenario
from mavformation.scenario.offline import run_scenario
from mavformation.scenario.schema import Scenario

SCENARIOS = Path(__file__).resolve().parent.parent / "tools" / "scenarios"
Rows = dict[int, np.ndarray]  # per vehicle: t, x, y, z, ref x, y, z, tilt, rescued, qp_us


ESTIMATOR_TILT: tuple[float, float] | None = None
"""``--estimator-tilt N,E``: every px4-profile vehicle's constant estimator tilt error [m/s^2]
in place of its drawn one (run_scenario's estimator_tilt_ne_m_s2)."""


def _draw(sc: Scenario, draw: int) -> Scenario:
    """Another estimator draw of the px4 profile: every start 1 mm per ``draw`` further north
    (its seed is the start position in mm; 0 = the file's)."""
    if draw == 0:
        return sc
    vs = tuple(
        dataclasses.replace(v, start_enu_m=(v.start_enu_m[0], v.start_enu_m[1] + draw / 1000.0,
                                            v.start_enu_m[2]))
        for v in sc.vehicles
    )  # fmt: skip
    return dataclasses.replace(sc, vehicles=vs)


def _fly(sc: Scenario, out: Path, draw: int = 0) -> Rows:
    sc = _draw(sc, draw)
    tilt = None if ESTIMATOR_TILT is None else {v.vehicle_id: ESTIMATOR_TILT for v in sc.vehicles}
    run_scenario(sc, out, record_timing=True, plots=False, estimator_tilt_ne_m_s2=tilt)
    rows: dict[int, list[list[float]]] = {}
    keys = ("t_s", "x_m", "y_m", "z_m", "ref_x_m", "ref_y_m", "ref_z_m", "tilt_deg", "qp_rescued")
    with (out / "telemetry.csv").open() as fh:
        for r in csv.DictReader(fh):
            qp = float(r["qp_solve_us"]) if r["qp_solve_us"] else np.nan
            rows.setdefault(int(r["vehicle"]), []).append([float(r[k]) for k in keys] + [qp])
    return {k: np.array(v) for k, v in rows.items()}


def _after(tr: np.ndarray, t0: float) -> np.ndarray:
    return tr[tr[:, 0] >= t0]


def _y_sep(a: np.ndarray, b: np.ndarray, t0: float) -> float:
    return float(np.min(np.abs(_after(a, t0)[:, 2] - _after(b, t0)[:, 2])))


def single(sets: list[str], out: Path, draw: int = 0) -> str:
    return _single_line(single_metrics(sets, out, draw))


def _single_line(m: dict[str, float]) -> str:
    return (
        f"tilt mean {m['tilt']:.2f} deg (std {m['tilt_std']:.3f}), sway {m['sway'] * 100:.2f} cm, "
        f"max err {m['err'] * 100:.2f} cm, rescued {m['rescued']:.1%}, "
        f"QP p50 {m['qp_ms']:.3f} ms"
    )


def single_metrics(sets: list[str], out: Path, draw: int = 0) -> dict[str, float]:
    sc = load_scenario(SCENARIOS / "paper_fig8.toml", sets)
    v2 = sc.vehicle(2)
    slots = tuple(s for s in sc.formation.slots if s.vehicle_id == 2)
    form = Formation(sc.formation.trajectory, slots)
    sc = dataclasses.replace(sc, vehicles=(dataclasses.replace(v2, collision=()),), formation=form)
    late = _after(_fly(sc, out, draw)[2], 8.0)
    e = late[:, 1:4] - late[:, 4:7]
    return {
        "tilt": float(late[:, 7].mean()), "tilt_std": float(late[:, 7].std()),
        "sway": float(np.ptp(e, axis=0).max()), "err": float(np.linalg.norm(e, axis=1).max()),
        "rescued": float(late[:, 8].mean()), "qp_ms": float(np.nanmedian(late[:, 9]) / 1000),
    }  # fmt: skip


def figures(sets: list[str], out: Path, draw: int = 0) -> list[str]:
    return figure_metrics(sets, out, draw)[0]


def figure_metrics(sets: list[str], out: Path, draw: int = 0) -> tuple[list[str], dict[str, float]]:
    def run(name: str) -> Rows:
        return _fly(load_scenario(SCENARIOS / f"{name}.toml", sets), out / name, draw)

    lines = []
    f8 = run("paper_fig8")
    err8 = max(
        float(np.linalg.norm(_after(t, 15.0)[:, 1:4] - _after(t, 15.0)[:, 4:7], axis=1).max())
        for t in f8.values()
    )
    lines.append(f"fig8: max error after 15 s {err8 * 100:.2f} cm (target < 5 cm)")
    y9 = float(_after(run("paper_fig9b")[2], 6.0)[:, 2].min())
    lines.append(f"fig9b: min y {y9:.4f} m (bound 3.45, tolerance 1.5 cm: {y9 >= 3.435})")
    f10 = run("paper_fig10")
    s10 = _y_sep(f10[1], f10[2], 6.0)
    lines.append(f"fig10: 1-2 y separation {s10:.4f} m (D 1.0, tolerance 4 cm: {s10 >= 0.96})")
    f11 = run("paper_fig11")
    s11 = {p: _y_sep(f11[p[0]], f11[p[1]], 0.0) for p in ((1, 2), (1, 3), (2, 3))}
    ok = all(s >= 0.9 for s in s11.values())
    lines.append(
        "fig11: y separations "
        + ", ".join(f"{a}-{b} {s:.3f}" for (a, b), s in s11.items())
        + f" m (D 0.95, tolerance 5 cm: {ok})"
    )
    return lines, {"fig8": err8, "fig9b": y9, "fig10": s10, "fig11": min(s11.values())}


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--plant", nargs="*", default=[], help="--set items of the vehicles")
    ap.add_argument("--controller", nargs="*", default=[], help="--set items of the controller")
    ap.add_argument("--only", choices=("single", "figures"), default=None)
    ap.add_argument("--estimator-tilt", metavar="N,E", help="px4 profile: every vehicle's "
                    "constant estimator tilt error [m/s^2] instead of its draw")  # fmt: skip
    ap.add_argument(
        "--write",
        nargs=2,
        metavar=("DOC", "BLOCK"),
        help="also put the output "
        "between <!-- lag_figures:BLOCK --> and <!-- /lag_figures:BLOCK --> in DOC",
    )
    args = ap.parse_args()
    out: list[str] = []
    if args.estimator_tilt:
        global ESTIMATOR_TILT
        n, e = (float(x) for x in args.estimator_tilt.split(","))
        ESTIMATOR_TILT = (n, e)
        out.append(f"estimator tilt error of every vehicle: N {n:+.3f}, E {e:+.3f} m/s^2")
    sets = list(args.plant) + list(args.controller)
    plant, ctrl = args.plant or "default vehicle", args.controller or "paper"
    out.append(f"plant: {plant}; controller: {ctrl}")
    print("\n".join(out), flush=True)
    with tempfile.TemporaryDirectory() as tmp:
        if args.only != "figures":
            out.append("single vehicle, fig 8's slot: " + single(sets, Path(tmp) / "single"))
            print(out[-1], flush=True)
        if args.only != "single":
            for line in figures(sets, Path(tmp)):
                out.append(line)
                print(line, flush=True)
    if args.write:
        write_block(Path(args.write[0]), args.write[1], out)
    return 0


def write_block(
    doc: Path, block: str, lines: list[str], script: str = "tools/lag_figures.py"
) -> None:
    """Replace the block's text in ``doc`` by ``lines`` and the command that made them
    (``script`` and this process's arguments); lines of lag_figures.py are fenced, others
    (markdown tables) are not."""
    import fcntl
    import shlex
    import sys

    start, end = f"<!-- lag_figures:{block} -->", f"<!-- /lag_figures:{block} -->"
    cmd = " ".join(shlex.quote(a) for a in [script, *sys.argv[1:]])
    fence = ["```"] if script == "tools/lag_figures.py" else []
    body = "\n".join(["", f"`.venv/bin/python {cmd}`:", "", *fence, *lines, *fence, ""])
    with open(doc, "r+", encoding="utf-8") as fh:  # several runs may write their blocks at once
        fcntl.flock(fh, fcntl.LOCK_EX)
        text = fh.read()
        if start not in text or end not in text:
            raise SystemExit(f"error: {doc}: no {start} ... {end} block")
        head, rest = text.split(start, 1)
        fh.seek(0)
        fh.write(head + start + body + end + rest.split(end, 1)[1])
        fh.truncate()


if __name__ == "__main__":
    raise SystemExit(main())
