"""summary.json and the paper-style plots, rebuilt from a run directory's telemetry.csv.

`mavformation report DIR` calls :func:`build_report`; the runners call it at the end of a run.
"""

from __future__ import annotations

import csv
import itertools
import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from mavformation.scenario.schema import Scenario

F64 = NDArray[np.float64]
USABLE = ("solved", "inaccurate")


@dataclass
class Track:
    t_s: F64
    pos: F64  # (T, 3) ENU
    ref: F64  # (T, 3)
    solve_us: F64
    status: list[str]
    fallback: F64
    rescued: F64
    tilt_deg: F64
    thrust_n: F64


def read_tracks(path: Path) -> dict[int, Track]:
    """Per vehicle arrays from telemetry.csv; a truncated last line (killed run) is skipped."""
    rows: dict[int, list[list[str]]] = {}
    with path.open(newline="") as fh:
        reader = csv.reader(fh)
        header = next(reader)
        idx = {k: i for i, k in enumerate(header)}
        for row in reader:
            if len(row) != len(header):
                continue
            rows.setdefault(int(row[idx["vehicle"]]), []).append(row)

    def col(rs: list[list[str]], *names: str) -> F64:
        return np.array([[float(r[idx[n]] or "nan") for n in names] for r in rs])

    out = {}
    for vid, rs in sorted(rows.items()):
        out[vid] = Track(
            t_s=col(rs, "t_s")[:, 0],
            pos=col(rs, "x_m", "y_m", "z_m"),
            ref=col(rs, "ref_x_m", "ref_y_m", "ref_z_m"),
            solve_us=col(rs, "qp_solve_us")[:, 0],
            status=[r[idx["qp_status"]] for r in rs],
            fallback=col(rs, "fallback")[:, 0],
            rescued=col(rs, "qp_rescued")[:, 0] if "qp_rescued" in idx else np.zeros(len(rs)),
            tilt_deg=col(rs, "tilt_deg")[:, 0],
            thrust_n=col(rs, "thrust_n")[:, 0],
        )
    return out


def _common_grid(tracks: dict[int, Track], dt_s: float) -> F64:
    t0 = max(tr.t_s[0] for tr in tracks.values())
    t1 = min(tr.t_s[-1] for tr in tracks.values())
    n = max(1, int(math.floor((t1 - t0) / dt_s + 1e-9)) + 1)
    return np.asarray(t0 + dt_s * np.arange(n), dtype=np.float64)


def _resample(tr: Track, grid: F64) -> F64:
    return np.column_stack([np.interp(grid, tr.t_s, tr.pos[:, a]) for a in range(3)])


def on_grid(tracks: dict[int, Track], scenario: Scenario) -> tuple[F64, dict[int, F64]]:
    """Every vehicle's positions on one time grid (real-time SIL samples at its own instants)."""
    grid = _common_grid(tracks, scenario.controller.ts_s)
    return grid, {vid: _resample(tr, grid) for vid, tr in tracks.items()}


def summarize(
    tracks: dict[int, Track], scenario: Scenario, on_grid: tuple[F64, dict[int, F64]]
) -> dict[str, Any]:
    grid, pos = on_grid
    min_sep: dict[str, float] = {}
    min_axis: dict[str, list[float]] = {}
    ids = sorted(pos)
    stacked = np.stack([pos[i] for i in ids]) if ids else np.zeros((0, 0, 3))  # (V, T, 3)
    for k, i in enumerate(ids[:-1]):  # vehicle i against every later j at once (same sums)
        d = stacked[k] - stacked[k + 1 :]  # (J, T, 3): pos[i] - pos[j]
        sep = np.min(np.linalg.norm(d, axis=2), axis=1).tolist()
        axis = np.min(np.abs(d), axis=1).tolist()
        for j, s_m, a_m in zip(ids[k + 1 :], sep, axis, strict=True):
            min_sep[f"{i}-{j}"] = round(s_m, 6)
            min_axis[f"{i}-{j}"] = [round(v, 6) for v in a_m]
    track_err: dict[str, float] = {}
    extent: dict[str, dict[str, list[float]]] = {}
    for vid, tr in tracks.items():
        after = tr.t_s >= scenario.settle_time_s
        e = np.linalg.norm(tr.pos[after] - tr.ref[after], axis=1)
        track_err[str(vid)] = round(float(np.max(e)), 6) if e.size else float("nan")
        extent[str(vid)] = {
            "min": [round(float(v), 6) for v in tr.pos.min(axis=0)],
            "max": [round(float(v), 6) for v in tr.pos.max(axis=0)],
        }
    # Realised violation of every collision rule while it was active (|r_i,a - r_j,a| >= d_a).
    viol = 0.0
    for v in scenario.vehicles:
        for rule in v.collision:
            if not rule.enabled or rule.neighbour_id not in pos or v.vehicle_id not in pos:
                continue
            on = grid >= rule.active_from_s
            d = np.abs(pos[v.vehicle_id][on] - pos[rule.neighbour_id][on])
            for a in range(3):
                if rule.d_m[a] > 0 and d.shape[0]:
                    viol = max(viol, float(np.max(rule.d_m[a] - d[:, a])))
    solve = np.concatenate([tr.solve_us for tr in tracks.values()])
    solve = solve[np.isfinite(solve)]
    failures = sum(int(np.sum(tr.fallback)) for tr in tracks.values())
    not_converged = sum(sum(s not in USABLE for s in tr.status) for tr in tracks.values())
    timing: dict[str, float | None] = {"p50": None, "p99": None, "max": None}
    if solve.size:
        timing = {
            "p50": round(float(np.percentile(solve, 50)), 1),
            "p99": round(float(np.percentile(solve, 99)), 1),
            "max": round(float(np.max(solve)), 1),
        }
    return {
        "scenario": scenario.name,
        "duration_s": round(float(grid[-1] - grid[0]), 3),
        "settle_time_s": scenario.settle_time_s,
        "min_separation_m": min_sep,
        "min_axis_separation_m": min_axis,
        "max_tracking_error_m": track_err,
        "extent_enu_m": extent,
        "max_constraint_violation_m": round(max(viol, 0.0), 6),
        "qp_solve_us": timing,
        "qp_failures": failures,  # steps flown on the failure policy's command
        "qp_not_converged": not_converged,  # steps whose solve stopped early (iterate used)
        "qp_rescued": int(sum(float(np.sum(tr.rescued)) for tr in tracks.values())),
        "max_tilt_deg": round(max(float(np.nanmax(tr.tilt_deg)) for tr in tracks.values()), 4),
    }


# Fixed margins (figure fractions) instead of bbox_inches="tight", which draws every figure twice
# to measure it; legends outside the axes at a fixed place instead of loc="best", which searches
# every line's points. PNGs written with light compression (zlib level 1).
_MARGINS = {"left": 0.08, "right": 0.80, "bottom": 0.11, "top": 0.91}
PNG_OPTIONS: dict[str, Any] = {"dpi": 110, "pil_kwargs": {"compress_level": 1}}


FIGURES = ("trajectories_xy", "separation", "position_time")


def plot(
    tracks: dict[int, Track],
    scenario: Scenario,
    out_dir: Path,
    on_grid: tuple[F64, dict[int, F64]],
    figures: tuple[str, ...] = FIGURES,
) -> list[Path]:
    """The PNGs named in ``figures`` (all three by default: x-y trajectories, separation, x/y/z
    over time) into ``out_dir``; the paths written."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    def legend(ax: Any, **kw: Any) -> None:
        ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), borderaxespad=0.0, **kw)

    def save(fig: Any, name: str) -> Path:
        path = out_dir / f"{name}.png"
        fig.savefig(path, **PNG_OPTIONS)
        plt.close(fig)
        return path

    paths = []
    if "trajectories_xy" in figures:
        fig, ax = plt.subplots(figsize=(8, 4.5))
        fig.subplots_adjust(**_MARGINS)
        for vid, tr in tracks.items():
            (line,) = ax.plot(tr.pos[:, 0], tr.pos[:, 1], label=f"r({vid})")
            ax.plot(tr.ref[:, 0], tr.ref[:, 1], "--", color=line.get_color(), label=f"r_d({vid})")
        ax.set_xlabel("x East [m]")
        ax.set_ylabel("y North [m]")
        ax.set_title(f"{scenario.name}: trajectories")
        ax.grid(True)
        legend(ax, fontsize=7, ncol=1 if len(tracks) <= 8 else 2)
        paths.append(save(fig, "trajectories_xy"))

    if "separation" in figures:
        grid, pos = on_grid
        fig, ax = plt.subplots(figsize=(8, 4))
        fig.subplots_adjust(**_MARGINS)
        for i, j in itertools.combinations(sorted(pos), 2):
            ax.plot(grid, np.linalg.norm(pos[i] - pos[j], axis=1), label=f"|r{i} - r{j}|")
        for v in scenario.vehicles:
            for rule in v.collision:
                if rule.enabled and max(rule.d_m) > 0:
                    ax.axhline(max(rule.d_m), color="k", ls=":", lw=0.8)
        ax.set_xlabel("t [s]")
        ax.set_ylabel("relative distance [m]")
        ax.set_title(f"{scenario.name}: separation")
        ax.grid(True)
        legend(ax, fontsize=8)
        paths.append(save(fig, "separation"))

    if "position_time" in figures:
        fig, axes = plt.subplots(3, 1, figsize=(8, 7), sharex=True)
        fig.subplots_adjust(left=0.08, right=0.80, bottom=0.07, top=0.95, hspace=0.08)
        for a, name in enumerate(("x [m]", "y [m]", "z [m]")):
            for vid, tr in tracks.items():
                (line,) = axes[a].plot(tr.t_s, tr.pos[:, a], label=f"vehicle {vid}")
                axes[a].plot(tr.t_s, tr.ref[:, a], "--", color=line.get_color(), lw=0.8)
            axes[a].set_ylabel(name)
            axes[a].grid(True)
        legend(axes[0], fontsize=8)
        axes[-1].set_xlabel("t [s]")
        axes[0].set_title(f"{scenario.name}: position over time (dashed: reference)")
        paths.append(save(fig, "position_time"))
    return paths


def build_report(
    run_dir: Path,
    scenario: Scenario,
    *,
    plots: bool = True,
    tracks: dict[int, Track] | None = None,
) -> dict[str, Any]:
    """summary.json (and the plots) of ``run_dir``; ``tracks``: its telemetry.csv already read
    (``read_tracks``), else it is read here."""
    if tracks is None:
        tracks = read_tracks(run_dir / "telemetry.csv")
    if not tracks:
        raise ValueError(f"{run_dir / 'telemetry.csv'}: no complete rows")
    grid = on_grid(tracks, scenario)
    summary = summarize(tracks, scenario, grid)
    (run_dir / "summary.json").write_text(json.dumps(summary, indent=2, sort_keys=True) + "\n")
    if plots:
        plot(tracks, scenario, run_dir, grid)
    return summary
