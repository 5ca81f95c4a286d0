"""What a sweep asks of one flight (docs/sweeps.md), from its telemetry and scenario.

- ``rule_margin_m``: the realised margin of the worst collision rule while it was active. For the
  paper's per-axis rule |r_i,a - r_j,a| - d_a per constrained axis, combined as the rule is
  enforced: the smallest over the axes (``collision_axes = "all"``) or the largest
  (``"dominant"``: one axis kept apart is the rule). For ``separation_rule = "halfspace"`` the
  ellipsoid's (|E (r_i - r_j)| - 1) min d_a, E = diag(1/d_a) over the axes with d_a > 0: for
  D = [d, d, 0] the horizontal distance minus d. Negative: the rule was broken by that much.
- ``recovered``: every vehicle within ``recovery_tol_m`` (3-D) of its slot reference at every
  sample from ``recovery_window_s`` after the last push ends (None without a push that ends);
  ``recovery_s``: from the last push's end until the error stays within the tolerance.
- ``max_climb_m``: the highest any vehicle went above its reference.
- ``min_distance_m``: the closest any two vehicles came (3-D), against 2 l.
- ``qp_p50_us`` / ``qp_p99_us``: the solve times, over every vehicle and step.
"""

from __future__ import annotations

import itertools
import math
from typing import Any

import numpy as np

from mavformation.scenario.report import Track
from mavformation.scenario.schema import Scenario


def _on_common_grid(tracks: dict[int, Track]) -> tuple[np.ndarray, dict[int, np.ndarray]]:
    """Offline runs sample every vehicle at the same steps; cut to the common span."""
    n = min(len(tr.t_s) for tr in tracks.values())
    grid = next(iter(tracks.values())).t_s[:n]
    return grid, {vid: tr.pos[:n] for vid, tr in tracks.items()}


def rule_margin_m(scenario: Scenario, grid: np.ndarray, pos: dict[int, np.ndarray]) -> float:
    worst = math.inf
    dominant = scenario.controller.collision_axes == "dominant"
    halfspace = scenario.controller.separation_rule == "halfspace"
    for v in scenario.vehicles:
        for rule in v.collision:
            if not rule.enabled or v.vehicle_id not in pos or rule.neighbour_id not in pos:
                continue
            on = grid >= rule.active_from_s
            axes = [a for a in range(3) if rule.d_m[a] > 0]
            if not on.any() or not axes:
                continue
            gap = np.abs(pos[v.vehicle_id][on] - pos[rule.neighbour_id][on])[:, axes]
            d = np.asarray([rule.d_m[a] for a in axes])
            if halfspace:
                per_t = (np.linalg.norm(gap / d, axis=1) - 1.0) * float(d.min())
            else:
                margin = gap - d
                per_t = margin.max(axis=1) if dominant else margin.min(axis=1)
            worst = min(worst, float(per_t.min()))
    return worst


def flight_metrics(
    scenario: Scenario, tracks: dict[int, Track], recovery_window_s: float, recovery_tol_m: float
) -> dict[str, Any]:
    grid, pos = _on_common_grid(tracks)
    err = np.stack(
        [
            np.linalg.norm(tr.pos[: len(grid)] - tr.ref[: len(grid)], axis=1)
            for tr in tracks.values()
        ]
    ).max(axis=0)  # the worst vehicle's error at each sample
    ends = [d.end_s for d in scenario.disturbances if math.isfinite(d.end_s)]
    recovered: bool | None = None
    recovery_s: float | None = None
    if ends:
        last = max(ends)
        after = grid >= last + recovery_window_s
        # A window beyond the flight's end cannot be judged: None, not a failure.
        recovered = bool(np.all(err[after] <= recovery_tol_m)) if after.any() else None
        bad = np.nonzero((grid >= last) & (err > recovery_tol_m))[0]
        if not bad.size:
            recovery_s = 0.0
        elif bad[-1] + 1 < len(grid):
            recovery_s = round(float(grid[bad[-1] + 1] - last), 3)
    climb = max(float(np.max(tr.pos[:, 2] - tr.ref[:, 2])) for tr in tracks.values())
    dmin = math.inf
    for i, j in itertools.combinations(sorted(pos), 2):
        dmin = min(dmin, float(np.min(np.linalg.norm(pos[i] - pos[j], axis=1))))
    solve = np.concatenate([tr.solve_us for tr in tracks.values()])
    solve = solve[np.isfinite(solve)]
    margin = rule_margin_m(scenario, grid, pos)
    return {
        "vehicles": len(tracks),
        "rule_margin_m": None if math.isinf(margin) else round(margin, 5),
        "recovered": recovered,
        "recovery_s": recovery_s,
        "max_climb_m": round(climb, 4),
        "min_distance_m": round(dmin, 4) if math.isfinite(dmin) else None,
        "qp_p50_us": round(float(np.percentile(solve, 50)), 1) if solve.size else None,
        "qp_p99_us": round(float(np.percentile(solve, 99)), 1) if solve.size else None,
        "qp_failures": int(sum(float(np.sum(tr.fallback)) for tr in tracks.values())),
    }
