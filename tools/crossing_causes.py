"""Why a crossing case broke the separation rule: fly its seed and read the half-space rows of
the worst pair from each step's QP (docs/sweeps_crossings.md, "Why cases broke the rule"):

    nice -n 10 .venv/bin/python tools/crossing_causes.py 3 18 19 20 26 28 \
        --set controller.separation_slack_exponent=0 --doc docs/sweeps_crossings.md --name p0

Per seed: the pair that came closest (horizontal distance minus d, as the sweep's margin), when
(which leg, how long after it began), and over the second before it, from both vehicles' QPs:

- the largest planned gap of a row 0.24 s ahead or more (how far inside its half-space the plan
  went) and at which step;
- the gap of the first row (step 4) at the worst moment: how far inside the plan chose to be;
- whether a deadlock turn was under way, and the smallest cosine between the first row's
  normal and the measured line between the pair (a flipped normal would be negative);
- the altitude difference at the worst moment (the rule is a vertical cylinder).

The rows are read by wrapping ``FormationAgent.finish`` (the step's rows and solved plan), the
flight itself is the sweep's (``mavformation.sweep.crossings``, the offline runner).
"""

from __future__ import annotations

import argparse
import itertools
import json
import sys
import tempfile
from pathlib import Path
from typing import Any

import numpy as np

from mavformation.agent import control
from mavformation.scenario.load import loads_scenario
from mavformation.scenario.offline import run_scenario
from mavformation.scenario.report import read_tracks
from mavformation.sweep.crossings import CrossingFormations, crossing_scenario_text

WINDOW_S = 1.0  # the second before the worst moment
FAR_STEP = 12  # rows at this step (0.24 s) and beyond are "far"


def fly(seed: int, sets: tuple[str, ...]) -> dict[str, Any]:
    log: dict[tuple[int, int], list[tuple[float, np.ndarray, bool, np.ndarray]]] = {}
    orig = control.FormationAgent.finish

    def finish(self: Any, p: Any, res: Any) -> Any:
        sep, rows = self.separation, p.separation
        if rows is not None and sep is not None:
            ys = res.predicted_y_enu_m.reshape(-1, 3)[sep.steps - 1]
            gap = rows.rhs_m - np.einsum("ksa,sa->ks", rows.normal_enu, ys)
            turning = bool(sep.rotated())
            for kk, j in enumerate(sep.neighbour_ids):
                if rows.active[kk]:
                    log.setdefault((self.cfg.vehicle_id, j), []).append(
                        (p.own.t_s, gap[kk].copy(), turning, rows.normal_enu[kk, :, :2].copy())
                    )
        return orig(self, p, res)

    control.FormationAgent.finish = finish  # type: ignore[method-assign]
    text = crossing_scenario_text(seed, CrossingFormations())
    sc = loads_scenario(text, f"<crossings seed {seed}>", sets)
    with tempfile.TemporaryDirectory(prefix="crossing-causes-") as tmp:
        out = Path(tmp)
        try:
            run_scenario(sc, out, plots=False)
        finally:
            control.FormationAgent.finish = orig  # type: ignore[method-assign]
        tr = read_tracks(out / "telemetry.csv")
        began = [b for _, b in json.loads((out / "legs.json").read_text())["began_s"]["1"]]
    n = min(len(t.t_s) for t in tr.values())
    t = next(iter(tr.values())).t_s[:n]
    worst = (np.inf, 0, 0, 0)
    for i, j in itertools.combinations(sorted(tr), 2):
        h = np.linalg.norm(tr[i].pos[:n, :2] - tr[j].pos[:n, :2], axis=1) - 1.0  # d = 1 m
        k = int(np.argmin(h))
        if h[k] < worst[0]:
            worst = (float(h[k]), i, j, k)
    m, i, j, k = worst
    tk = float(t[k])
    leg = sum(1 for b in began if tk >= b) - 1
    steps = np.arange(1, 21) * 4  # the rows' steps (N = 80, S = 20)
    far, near, turning, cos_min = (0.0, 0), -np.inf, False, 1.0
    line = {round(float(tt), 2): q for q, tt in enumerate(t)}
    for a, b in ((i, j), (j, i)):
        for tt, gap, turn, nu in log.get((a, b), []):
            if not tk - WINDOW_S <= tt <= tk:
                continue
            s = int(np.argmax(np.where(steps >= FAR_STEP, gap, -np.inf)))
            if gap[s] > far[0]:
                far = (float(gap[s]), int(steps[s]))
            if abs(tt - tk) < 1e-6:
                near = max(near, float(gap[0]))
                turning |= turn
            q = line.get(round(tt, 2))
            if q is not None:
                rel = tr[a].pos[q, :2] - tr[b].pos[q, :2]
                cos_min = min(cos_min, float(nu[0] @ rel) / max(float(np.linalg.norm(rel)), 1e-9))
    return {
        "seed": seed, "vehicles": len(tr), "pair": f"{i}-{j}", "margin_m": m, "t_s": tk,
        "leg": leg, "into_leg_s": tk - began[leg], "far_gap_m": far[0], "far_step": far[1],
        "near_gap_m": near, "turning": turning, "cos_min": cos_min,
        "dz_m": float(tr[i].pos[k, 2] - tr[j].pos[k, 2]),
    }  # fmt: skip


def table(rows: list[dict[str, Any]], sets: tuple[str, ...]) -> str:
    head = (
        f"`.venv/bin/python tools/crossing_causes.py {' '.join(sys.argv[1:])}`\n\n"
        "| seed | vehicles | worst pair | margin (m) | at (s) | leg, s after it began "
        "| largest far-row gap in the 1 s before (m @ step) | step-4 gap at the worst (m) "
        "| deadlock turn under way | least cos(normal, line) | dz (m) |\n"
        "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |\n"
    )
    body = "".join(
        f"| {r['seed']} | {r['vehicles']} | {r['pair']} | {r['margin_m']:.3f} | {r['t_s']:.2f} "
        f"| {r['leg']}, {r['into_leg_s']:.1f} | {r['far_gap_m']:.3f} @ {r['far_step']} "
        f"| {r['near_gap_m']:.3f} | {'yes' if r['turning'] else 'no'} | {r['cos_min']:.2f} "
        f"| {r['dz_m']:+.3f} |\n"
        for r in rows
    )
    return head + body


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("seeds", type=int, nargs="+")
    ap.add_argument("--set", action="append", default=[], help="KEY=VALUE, as the sweep's")
    ap.add_argument("--doc", type=Path, help="write between the crossing_causes NAME markers")
    ap.add_argument("--name", default="p0", help="the markers' NAME")
    args = ap.parse_args()
    sets = ("controller.solver=daqp", *args.set)
    mark = (f"<!-- crossing_causes {args.name} -->", f"<!-- /crossing_causes {args.name} -->")
    if args.doc is not None and not all(mk in args.doc.read_text() for mk in mark):
        sys.exit(f"error: {args.doc}: needs the lines {mark[0]} and {mark[1]}")
    text = table([fly(s, sets) for s in args.seeds], sets)
    if args.doc is None:
        print(text)
        return
    doc = args.doc.read_text()
    a, b = doc.index(mark[0]) + len(mark[0]), doc.index(mark[1])
    args.doc.write_text(doc[:a] + "\n" + text + doc[b:])


if __name__ == "__main__":
    main()
