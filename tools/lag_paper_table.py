"""Issue 10's last row, offline: the paper figures (8, 9(b), 10, 11) per vehicle profile with
the lag-aware MPC, from the paper's files and from their half-space twins, against the checks
and tolerances of tests/test_paper_figures.py.

    nice -n 10 .venv/bin/python tools/lag_paper_table.py --jobs 2 \\
        --out docs/real_autopilots_paper_figures.md

Each case is ``mavformation scenario run FILE --profile NAME`` (``ideal``: the file as it is,
the paper's vehicle and MPC), on the offline runner (simulated clock: the figures do not depend
on the machine's load). ``arducopter, push x mass``: the arducopter profile on a copy of the
file whose pushes are scaled by the airframe's mass ratio (3 kg against the file's 1 kg;
tools/real_autopilots_swarm.scaled_scenario), the file's acceleration, so the same share of the
lateral authority. Fig 8 has no half-space twin (no rules): the same flight in both blocks.
Results go to a JSON beside the document (``--json``); ``--from-json`` renders it again.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
SCEN = REPO / "tools" / "scenarios"
FIGS = ("paper_fig8", "paper_fig9b", "paper_fig10", "paper_fig11")
TWINS = {"paper_fig9b", "paper_fig10", "paper_fig11"}  # files with a *_halfspace twin
VARIANTS = ("ideal", "px4", "arducopter", "arducopter, push x mass")
RULES = ("paper", "halfspace")
# tests/test_paper_figures.py: (check, bound, tolerance): held when value >= bound - tol
# (Fig 8: error <= 5 cm); Fig 10's height: issue 10's "within 0.3 m of its height".
TARGETS = {
    "fig8_err_m": "< 0.05",
    "fig9b_min_y_m": ">= 3.435",
    "fig10_sep_m": ">= 0.96",
    "fig10_dz_m": "<= 0.3",
    "fig11_min_sep_m": ">= 0.90",
}


def held(key: str, v: float) -> bool:
    op, bound = TARGETS[key].split()
    b = float(bound)
    return {"<": v < b, "<=": v <= b, ">=": v >= b}[op]


def tracks(path: Path) -> dict[int, np.ndarray]:
    """Per vehicle: t, x, y, z, ref x, y, z (telemetry.csv)."""
    from tools.real_autopilots_cases import read_telemetry

    out = {}
    for vid, t in read_telemetry(path).items():
        cols = ("t_s", "x_m", "y_m", "z_m", "ref_x_m", "ref_y_m", "ref_z_m")
        out[vid] = np.column_stack([t[k] for k in cols])
    return out


def _after(tr: np.ndarray, t0: float) -> np.ndarray:
    return tr[tr[:, 0] >= t0]


def _y_sep(a: np.ndarray, b: np.ndarray, t0: float) -> float:
    n = min(len(a), len(b))  # both at the control period from t = 0
    a, b = a[:n], b[:n]
    w = a[:, 0] >= t0
    return float(np.min(np.abs(a[w, 2] - b[w, 2])))


def metrics(fig: str, tr: dict[int, np.ndarray]) -> dict[str, float]:
    """The checks of tests/test_paper_figures.py on one flight's tracks."""
    if fig == "paper_fig8":
        late = [_after(t, 15.0) for t in tr.values()]
        return {"fig8_err_m": max(float(np.linalg.norm(t[:, 1:4] - t[:, 4:7], axis=1).max())
                                  for t in late)}  # fmt: skip
    if fig == "paper_fig9b":
        return {"fig9b_min_y_m": float(_after(tr[2], 6.0)[:, 2].min())}
    if fig == "paper_fig10":
        on = _after(tr[2], 6.0)
        return {"fig10_sep_m": _y_sep(tr[1], tr[2], 6.0),
                "fig10_dz_m": float(np.abs(on[:, 3] - on[:, 6]).max())}  # fmt: skip
    pairs = ((1, 2), (1, 3), (2, 3))
    return {"fig11_min_sep_m": min(_y_sep(tr[a], tr[b], 0.0) for a, b in pairs)}


def scenario_file(fig: str, rule: str) -> Path:
    twin = rule == "halfspace" and fig in TWINS
    return SCEN / (f"{fig}_halfspace.toml" if twin else f"{fig}.toml")


def fly(case: tuple[str, str, str]) -> dict[str, Any]:
    variant, rule, fig = case
    from mavformation.scenario.load import profile_overrides
    from tools.real_autopilots_swarm import scaled_scenario

    src = scenario_file(fig, rule)
    prof = variant.split(",")[0]
    with tempfile.TemporaryDirectory(prefix="lag_table_") as tmp:
        if variant.endswith("push x mass"):
            src = scaled_scenario(src, Path(tmp) / src.name, prof)
        sets = [] if prof == "ideal" else list(profile_overrides(prof))
        cmd = [sys.executable, "-m", "mavformation.cli", "scenario", "run", str(src),
               "--out", f"{tmp}/run", "--quiet", "--no-plots", "--no-recording",
               "--reproducible"]  # fmt: skip
        for s in sets:
            cmd += ["--set", s]
        r = subprocess.run(cmd, capture_output=True, text=True, cwd=REPO)
        if r.returncode != 0:
            return {"error": (r.stderr or r.stdout).strip().splitlines()[-1][:200]}
        return metrics(fig, tracks(Path(tmp) / "run" / "telemetry.csv"))


# Fig 8 on the px4 profile, what keeps it: parts of the profile's EKF2 model off (Px4Gains
# fields at 0: the reported position is then the truth / the attitude estimate has no tilt
# error), and the disturbance observer's T (the preset's 0.1 s; 0: off, the alpha-beta
# velocity of velocity_from_position_tau_s instead).
NO_POSITION = {"ekf_pos_vel_sd_m_s": 0.0, "ekf_pos_noise_m": 0.0}
NO_TILT = {"ekf_tilt_bias_n_m_s2": 0.0, "ekf_tilt_bias_e_m_s2": 0.0,
           "ekf_tilt_offset_sd_m_s2": 0.0, "ekf_tilt_wander_m_s2": 0.0}  # fmt: skip
FIG8_PARTS: dict[str, tuple[dict[str, float], tuple[str, ...]]] = {
    "the px4 preset (EKF2 position and tilt errors, observer T 0.1 s)": ({}, ()),
    "no EKF2 position error": (NO_POSITION, ()),
    "no EKF2 tilt error": (NO_TILT, ()),
    "neither": ({**NO_POSITION, **NO_TILT}, ()),
    "observer off": ({}, ("controller.disturbance_observer_tau_s=0.0",)),
    "observer T 0.05 s": ({}, ("controller.disturbance_observer_tau_s=0.05",)),
    "observer T 0.2 s": ({}, ("controller.disturbance_observer_tau_s=0.2",)),
    "observer off, no EKF2 position error": (NO_POSITION,
                                             ("controller.disturbance_observer_tau_s=0.0",)),
    "rho 1 (a slower loop than the preset's 0.3)": ({}, ("controller.rho=1.0",)),
    "rho 0.1 (faster, a smaller delay margin: docs/mpc.md)": ({}, ("controller.rho=0.1",)),
    "rho 1, no EKF2 tilt error": (NO_TILT, ("controller.rho=1.0",)),
    "rho 0.1, no EKF2 tilt error": (NO_TILT, ("controller.rho=0.1",)),
}  # fmt: skip


def fly_fig8_part(name: str) -> dict[str, Any]:
    """paper_fig8 on the px4 profile with FIG8_PARTS[name]: in this process, the profile's
    gains replaced where the airframes are built (as tests/simulator/test_px4_position_error.py
    switches the position error off), then the run's max error after 15 s per vehicle."""
    import dataclasses

    from mavformation.scenario.load import load_scenario, profile_overrides
    from mavformation.scenario.offline import run_scenario
    from sim_vehicles.physics import fleet

    gains, sets = FIG8_PARTS[name]
    own = fleet.get_profile  # type: ignore[attr-defined]

    def get_profile(profile: str) -> Any:
        prof = own(profile)
        if profile != "px4" or not gains:
            return prof
        return dataclasses.replace(prof, gains=dataclasses.replace(prof.gains, **gains))

    setattr(fleet, "get_profile", get_profile)  # noqa: B010
    try:
        sc = load_scenario(SCEN / "paper_fig8.toml", [*profile_overrides("px4"), *sets])
        with tempfile.TemporaryDirectory(prefix="lag_fig8_") as tmp:
            run_scenario(sc, Path(tmp), record_timing=False, plots=False)
            tr = tracks(Path(tmp) / "telemetry.csv")
    finally:
        setattr(fleet, "get_profile", own)  # noqa: B010
    late = {v: _after(t, 15.0) for v, t in tr.items()}
    return {str(v): float(np.linalg.norm(t[:, 1:4] - t[:, 4:7], axis=1).max())
            for v, t in late.items()}  # fmt: skip


def render(doc: dict[str, Any]) -> str:
    cols = list(TARGETS)
    heads = {
        "fig8_err_m": "Fig 8 max error after 15 s [m]",
        "fig9b_min_y_m": "Fig 9(b) vehicle 2 min y [m]",
        "fig10_sep_m": "Fig 10 1-2 min y distance [m]",
        "fig10_dz_m": "Fig 10 vehicle 2 max height error [m]",
        "fig11_min_sep_m": "Fig 11 min pair y distance [m]",
    }
    lines = [
        "# The paper figures offline per vehicle profile, lag-aware MPC",
        "",
        "Generated by `tools/lag_paper_table.py` (do not edit by hand; raw results in",
        "[real_autopilots_paper_figures.json](real_autopilots_paper_figures.json)); the docstring",
        "of that script says what each case flies. This file: "
        f"`{doc['cmd']}`; commit {doc['commit']}.",
        "",
        "Each cell: the value and whether it meets its target (the checks and tolerances of",
        "tests/test_paper_figures.py, measured after 15 s for Fig 8 and from 6 s for the rules;",
        "Fig 10's height: issue 10's 0.3 m). `--profile NAME`: the vehicles fly our NAME profile",
        "and the MPC models its inner loop with the preset of that name (docs/scenarios.md).",
        "",
        "| files | profile | " + " | ".join(f"{heads[c]} ({TARGETS[c]})" for c in cols) + " |",
        "| --- | --- | " + " | ".join("---" for _ in cols) + " |",
    ]
    for rule in RULES:
        for variant in VARIANTS:
            cells = []
            for c in cols:
                fig = "paper_" + c.split("_")[0]
                r = doc["results"].get(f"{variant}|{rule}|{fig}")
                if r is None:
                    cells.append("not flown")
                elif "error" in r:
                    cells.append(f"error: {r['error']}")
                else:
                    cells.append(f"{r[c]:.4f} {'yes' if held(c, r[c]) else '**no**'}")
            name = "paper's" if rule == "paper" else "`*_halfspace`"
            lines.append(f"| {name} | {variant} | " + " | ".join(cells) + " |")
    lines.append("")
    parts = doc.get("fig8_parts")
    if parts:
        lines += [
            "## Fig 8 on the `px4` profile: what keeps it above 5 cm",
            "",
            "`--fig8-parts`: paper_fig8 with `--profile px4`, parts of the profile's EKF2 model",
            "switched off (sim_vehicles/physics/px4_estimator.py: the position error the agent",
            "sees, and the attitude estimate's tilt error, an acceleration it does not see), and",
            "the disturbance observer's T varied. Max 3-D error after 15 s per vehicle:",
            "",
            "| case | vehicle 1 [m] | vehicle 2 [m] | vehicle 3 [m] | worst (< 0.05) |",
            "| --- | --- | --- | --- | --- |",
        ]
        for name, r in parts.items():
            worst = max(r.values())
            ok = "yes" if held("fig8_err_m", worst) else "**no**"
            lines.append(f"| {name} | " + " | ".join(f"{r[k]:.4f}" for k in ("1", "2", "3"))
                         + f" | {worst:.4f} {ok} |")  # fmt: skip
        lines.append("")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("--out", default=str(REPO / "docs" / "real_autopilots_paper_figures.md"))
    p.add_argument("--json", help="raw results (default: --out with .json)")
    p.add_argument("--jobs", type=int, default=1)
    p.add_argument("--variants", nargs="+", choices=VARIANTS, default=list(VARIANTS))
    p.add_argument("--rules", nargs="+", choices=RULES, default=list(RULES))
    p.add_argument("--from-json", action="store_true", help="render --json again, fly nothing")
    p.add_argument("--fig8-parts", action="store_true",
                   help="fly only Fig 8 on px4 with parts of its EKF2 model off (FIG8_PARTS), "
                   "into --json's results")  # fmt: skip
    args = p.parse_args(argv)
    out = Path(args.out)
    js = Path(args.json) if args.json else out.with_suffix(".json")
    if args.from_json:
        doc = json.loads(js.read_text())
    elif args.fig8_parts:
        doc = json.loads(js.read_text())
        with ProcessPoolExecutor(max_workers=args.jobs) as pool:
            parts = list(pool.map(fly_fig8_part, FIG8_PARTS))
        doc["fig8_parts"] = dict(zip(FIG8_PARTS, parts, strict=True))
        doc["cmd"] += "; then " + " ".join(["tools/lag_paper_table.py", *(argv or sys.argv[1:])])
        js.write_text(json.dumps(doc, indent=1) + "\n")
    else:
        cases = [(v, r, f) for r in args.rules for v in args.variants for f in FIGS
                 if r == "paper" or f in TWINS]  # fmt: skip
        with ProcessPoolExecutor(max_workers=args.jobs) as pool:
            res = list(pool.map(fly, cases))
        head = subprocess.run(["git", "-C", str(REPO), "rev-parse", "--short", "HEAD"],
                              capture_output=True, text=True).stdout.strip()  # fmt: skip
        given = argv if argv is not None else sys.argv[1:]
        shown = " ".join(["tools/lag_paper_table.py", *given])
        doc = {"commit": head, "cmd": shown, "results": {}}
        for (v, r, f), m in zip(cases, res, strict=True):
            doc["results"][f"{v}|{r}|{f}"] = m
            if r == "paper" and f not in TWINS and "halfspace" in args.rules:
                doc["results"][f"{v}|halfspace|{f}"] = m  # Fig 8: one flight, both blocks
        js.write_text(json.dumps(doc, indent=1) + "\n")
    out.write_text(render(doc))
    print(out.read_text())
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
