"""The sweep's tables and plots, from its records (results.jsonl).

``table.md`` holds only what a flight determines (success rates, margins, climbs, distances):
the same sweep gives the same table wherever it ran. Solve times depend on the machine and go
to ``timing.md``.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any


def _fmt(v: float | None, digits: int = 3) -> str:
    return "—" if v is None or (isinstance(v, float) and math.isnan(v)) else f"{v:.{digits}f}"


def _pct(k: int, n: int) -> str:
    return "—" if n == 0 else f"{100.0 * k / n:.1f} % ({k}/{n})"


def group_rows(
    records: list[dict[str, Any]], rule_tol_m: float, two_l_m: float
) -> list[dict[str, Any]]:
    """One row per group, in the order groups first appear."""
    groups: dict[str, list[dict[str, Any]]] = {}
    for r in records:
        groups.setdefault(r["group"], []).append(r)
    rows = []
    for name, rs in groups.items():
        ok = [r for r in rs if r["error"] is None]
        ruled = [r for r in ok if r["rule_margin_m"] is not None]
        pushed = [r for r in ok if r["recovered"] is not None]
        dists = [r["min_distance_m"] for r in ok if r["min_distance_m"] is not None]
        rows.append(
            {
                "group": name,
                "cases": len(rs),
                "errors": len(rs) - len(ok),
                "rule_held": (sum(r["rule_margin_m"] >= -rule_tol_m for r in ruled), len(ruled)),
                "worst_margin_m": min((r["rule_margin_m"] for r in ruled), default=None),
                "recovered": (sum(bool(r["recovered"]) for r in pushed), len(pushed)),
                "max_climb_m": max((r["max_climb_m"] for r in ok), default=None),
                "clear_2l": (sum(d >= two_l_m for d in dists), len(dists)),
                "min_distance_m": min(dists, default=None),
                "qp_failures": sum(r["qp_failures"] for r in ok),
                "legs": _legs_cells(ok),
            }
        )
    return rows


def _legs_cells(ok: list[dict[str, Any]]) -> dict[str, Any] | None:
    """Formation changes (records with legs): every leg reached, agents agreed, worst error."""
    legged = [r for r in ok if r.get("legs_total")]
    if not legged:
        return None
    worst = [e for r in legged for e in r["leg_error_m"] if e is not None]
    return {
        "all_reached": (sum(r["legs_reached"] == r["legs_total"] for r in legged), len(legged)),
        "agreed": (sum(bool(r["legs_agreed"]) for r in legged), len(legged)),
        "legs": (sum(r["legs_reached"] for r in legged), sum(r["legs_total"] for r in legged)),
        "worst_leg_error_m": max(worst, default=None),
    }


def render_tables(
    name: str,
    records: list[dict[str, Any]],
    rule_tol_m: float,
    recovery: str,
    two_l_m: float,
    leg_tol_m: float = 0.3,
    total: int | None = None,
) -> tuple[str, str]:
    """(table.md, timing.md) texts; ``leg_tol_m``: a leg's "reached" (the spec's recovery_tol_m);
    ``total``: the sweep's case count (a partial sweep's title says how many of it were flown)."""
    rows = group_rows(records, rule_tol_m, two_l_m)
    count = f"{len(records)} cases"
    if total is not None and total != len(records):
        count = f"{len(records)} of {total} cases (partial)"
    lines = [
        f"# Sweep {name}: {count}",
        "",
        f"Rule held: realised margin >= -{rule_tol_m:g} m. Recovered: {recovery}. "
        f"Clear: never closer than 2 l = {two_l_m:g} m in 3-D.",
        "",
        "| group | cases | errors | rule held | worst margin (m) | recovered | max climb (m) "
        "| clear of 2 l | min 3-D distance (m) | QP fallbacks |",
        "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |",
    ]
    for r in rows:
        lines.append(
            f"| {r['group']} | {r['cases']} | {r['errors']} | {_pct(*r['rule_held'])} "
            f"| {_fmt(r['worst_margin_m'])} | {_pct(*r['recovered'])} | {_fmt(r['max_climb_m'])} "
            f"| {_pct(*r['clear_2l'])} | {_fmt(r['min_distance_m'])} | {r['qp_failures']} |"
        )
    legged = [r for r in rows if r["legs"] is not None]
    if legged:
        lines += [
            "",
            "Formation changes: a leg is reached when, after its slot ramp and before the next "
            f"leg, every vehicle is within {leg_tol_m:g} m of its slot at once; a "
            "deadlock would leave a leg unreached (the next waits for it).",
            "",
            "| group | cases with every leg reached | legs reached | agents agreed on every "
            "change | worst leg's closest approach (m) |",
            "| --- | --- | --- | --- | --- |",
        ]
        for r in legged:
            c = r["legs"]
            lines.append(
                f"| {r['group']} | {_pct(*c['all_reached'])} | {_pct(*c['legs'])} "
                f"| {_pct(*c['agreed'])} | {_fmt(c['worst_leg_error_m'])} |"
            )
    errors = [r for r in records if r["error"] is not None]
    if errors:
        lines += ["", "Errors:", ""] + [f"- {r['case']}: {r['error']}" for r in errors[:50]]
    timing = [
        f"# Sweep {name}: solve and flight times (machine dependent), {count}",
        "",
        "| group | QP p50 (us), median over cases | QP p99 (us), worst case "
        "| flight wall time (s), total | wall per case (s), median / max "
        "| CPU per case (s), mean / median / max |",
        "| --- | --- | --- | --- | --- | --- |",
    ]
    for group in dict.fromkeys(r["group"] for r in records):
        ok = [r for r in records if r["group"] == group and r["error"] is None]
        p50 = sorted(r["qp_p50_us"] for r in ok if r["qp_p50_us"] is not None)
        p99 = [r["qp_p99_us"] for r in ok if r["qp_p99_us"] is not None]
        wall = sum(r["wall_s"] for r in records if r["group"] == group)
        med = p50[len(p50) // 2] if p50 else None
        walls = sorted(r["wall_s"] for r in records if r["group"] == group)
        cpus = sorted(r["cpu_s"] for r in records if r["group"] == group and "cpu_s" in r)
        timing.append(
            f"| {group} | {_fmt(med, 1)} | {_fmt(max(p99, default=None), 1)} | {wall:.1f} "
            f"| {_median_max(walls)} | {_mean(cpus)} / {_median_max(cpus)} |"
        )
    return "\n".join(lines) + "\n", "\n".join(timing) + "\n"


def _mean(values: list[float]) -> str:
    return f"{sum(values) / len(values):.1f}" if values else "—"


def _median_max(sorted_values: list[float]) -> str:
    if not sorted_values:
        return "—"
    return f"{sorted_values[len(sorted_values) // 2]:.1f} / {sorted_values[-1]:.1f}"


def plot_records(records: list[dict[str, Any]], out: Path, rule_tol_m: float) -> list[Path]:
    """Histograms of the rule margin and the climb, and the recovery times (one PNG)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    ok = [r for r in records if r["error"] is None]
    fig, ax = plt.subplots(1, 3, figsize=(13, 3.6))
    margins = [r["rule_margin_m"] for r in ok if r["rule_margin_m"] is not None]
    ax[0].hist(margins, bins=40)
    ax[0].axvline(-rule_tol_m, color="r", ls="--", label=f"-{rule_tol_m:g} m")
    ax[0].set(xlabel="worst rule margin (m)", ylabel="cases")
    ax[0].legend()
    ax[1].hist([r["max_climb_m"] for r in ok], bins=40)
    ax[1].set(xlabel="max climb above reference (m)")
    rec = sorted(r["recovery_s"] for r in ok if r["recovery_s"] is not None)
    if rec:
        ax[2].plot(rec, [(i + 1) / len(rec) for i in range(len(rec))])
    ax[2].set(xlabel="recovery time after the last push (s)", ylabel="share of cases")
    fig.tight_layout()
    path = out / "sweep.png"
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return [path]


def read_records(path: Path) -> list[dict[str, Any]]:
    """The records of results.jsonl; a torn last line (a killed sweep) is skipped."""
    if not path.exists():
        return []
    out = []
    for line in path.read_text().splitlines():
        try:
            out.append(json.loads(line))
        except json.JSONDecodeError:
            continue
    return out
