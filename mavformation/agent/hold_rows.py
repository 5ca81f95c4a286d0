"""The agent's collision bounds of the hold prediction on floats (FormationAgent._hold_rows).

A step has a few neighbours: the same IEEE operations as core.constraints.merged_bounds,
dominant_axes and the agent's stale margin on arrays, without their per-call overhead
(tests/core/test_agent_float_rows.py checks the bits against the array path).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence

import numpy as np
from numpy.typing import NDArray

from mavformation.agent.ports import NeighbourState, OwnState
from mavformation.core.params import MpcConfig

F64 = NDArray[np.float64]
Rule = tuple[int, tuple[float, float, float], float]  # (neighbour id, D, active from s)
Rows = tuple[F64, F64, tuple[int, ...], tuple[int, ...], tuple[int, ...]]


def hold_rows(
    mpc: MpcConfig,
    stale_after_s: float,
    stale_margin_max_m: float,
    rules: Sequence[Rule],
    own: OwnState,
    neighbours: Mapping[int, NeighbourState],
) -> Rows | None:
    """(lo, hi, ids, stale, missing) as FormationAgent._collision_rows gives them with
    ``neighbour_prediction = "hold"``; None when a coordinate is not finite (the array path then
    keeps numpy's NaN semantics)."""
    t_s = own.t_s
    own_p = np.asarray(own.pos_enu_m, dtype=np.float64).tolist()
    check = own_p[0] + own_p[1] + own_p[2]  # inf or NaN if any coordinate is
    dominant = mpc.collision_axes == "dominant"
    ignore = dominant or mpc.zero_axis_rule == "ignore"  # rows of d_a = 0 skipped
    inf = math.inf
    lo, hi = [-inf, -inf, -inf], [inf, inf, inf]
    ids: list[int] = []
    stale: list[int] = []
    missing: list[int] = []
    for nid, d_m, active_from_s in rules:
        if t_s < active_from_s:
            continue
        nb = neighbours.get(nid)
        if nb is None:
            missing.append(nid)
            continue
        age_s = t_s - nb.t_s
        p = np.asarray(nb.pos_enu_m, dtype=np.float64).tolist()
        d: Sequence[float] = d_m
        if age_s > 0.0:  # a late state: dead-reckoned for its age (see _collision_rows)
            v = np.asarray(nb.vel_enu_m_s, dtype=np.float64).tolist()
            h = min(age_s, stale_after_s)
            p = [p[0] + v[0] * h, p[1] + v[1] * h, p[2] + v[2] * h]
            if age_s > stale_after_s:  # D grown by _stale_margin_m
                stale.append(nid)
                t = age_s - stale_after_s
                grow = 0.5 * (mpc.g_m_s2 * math.tan(math.radians(mpc.phi_max_deg))) * t * t
                mx = stale_margin_max_m
                d = [d[a] + float(d[a] > 0) * min(abs(v[a]) * t + grow, mx) for a in range(3)]
        ids.append(nid)
        check += p[0] + p[1] + p[2] + d[0] + d[1] + d[2]
        if dominant:  # D on the axis of the largest |rel_a| / d_a only (dominant_axes)
            best, best_a = -inf, 0  # the first axis of the largest ratio, as argmax
            for a in range(3):
                if d[a] > 0.0:
                    r = abs(own_p[a] - p[a]) / d[a]
                    if r > best:
                        best, best_a = r, a
            keep = d[best_a] if d[best_a] > 0.0 else 0.0
            d = [0.0, 0.0, 0.0]
            d[best_a] = keep
        for a in range(3):
            da = d[a]
            if ignore and da == 0.0:
                continue
            if own_p[a] - p[a] > 0.0:  # (4)-(12): stay above the neighbour on axis a
                c = p[a] + da
                if c > lo[a]:
                    lo[a] = c
            else:
                c = p[a] - da
                if c < hi[a]:
                    hi[a] = c
    if not math.isfinite(check):
        return None
    return np.array(lo), np.array(hi), tuple(ids), tuple(stale), tuple(missing)
