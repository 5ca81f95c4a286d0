"""Write README's generated sections from runs and from the tree: ``make docs-tables``.

Sections sit between ``<!-- docs-tables:NAME begin -->`` and ``<!-- docs-tables:NAME end -->``:
- ``paper``: the paper table (Figs 8-11), from offline runs of tools/scenarios (reproducible:
  no wall-clock times, so the same code gives the same table; tests/test_docs_tables.py checks
  the committed one);
- ``layout``: every package and folder with its modules, from the tree;
- ``bench``: issue 12's benchmark targets beside the figures of the committed docs/bench.json
  (written by ``make bench``; tools/bench_targets.py renders it).

    python tools/docs_tables.py                 # run the scenarios, rewrite README.md
    python tools/docs_tables.py --runs DIR      # reuse DIR/<scenario>/telemetry.csv where present
    python tools/docs_tables.py --check         # exit 1 if README.md differs (nothing written)
"""

from __future__ import annotations

import argparse
import ast
import csv
import re
import sys
import tempfile
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from mavformation.scenario.load import load_scenario  # noqa: E402
from mavformation.scenario.schema import Scenario  # noqa: E402

SCENARIOS = REPO / "tools" / "scenarios"
README = REPO / "README.md"
Tracks = dict[int, np.ndarray]  # per vehicle (T, 7): t, x, y, z, ref x, y, z (ENU, m)
RunDir = Callable[[str], Path]  # scenario name -> its offline run directory


def read_tracks(run_dir: Path) -> Tracks:
    rows: dict[int, list[list[float]]] = {}
    cols = ("t_s", "x_m", "y_m", "z_m", "ref_x_m", "ref_y_m", "ref_z_m")
    with (run_dir / "telemetry.csv").open(newline="") as fh:
        for r in csv.DictReader(fh):
            rows.setdefault(int(r["vehicle"]), []).append([float(r[k]) for k in cols])
    return {k: np.array(v) for k, v in sorted(rows.items())}


def _after(tr: np.ndarray, t0_s: float) -> np.ndarray:
    return tr[tr[:, 0] >= t0_s]


def y_separation_m(a: np.ndarray, b: np.ndarray, t0_s: float) -> float:
    """min |y_a - y_b| from t0_s on (offline: both sampled at the same instants)."""
    a, b = _after(a, t0_s), _after(b, t0_s)
    if not np.array_equal(a[:, 0], b[:, 0]):
        raise ValueError("tracks sampled at different instants")
    return float(np.min(np.abs(a[:, 2] - b[:, 2])))


def push_n(sc: Scenario) -> float:
    """The magnitude of the scenario's (one) disturbance force [N]."""
    (d,) = sc.disturbances
    return float(np.linalg.norm(d.force_enu_n))


def rule_d_m(sc: Scenario, vehicle_id: int) -> float:
    """The largest D component of a vehicle's collision rules [m]."""
    v = next(v for v in sc.vehicles if v.vehicle_id == vehicle_id)
    return max(max(r.d_m) for r in v.collision if r.enabled)


def _cm(x_m: float) -> str:
    return f"{x_m * 100:g} cm"


# Tolerances: those of tests/test_paper_figures.py (the table says what the test holds).
FIG9B_TOL_M, FIG10_TOL_M, FIG11_TOL_M, FIG8_TOL_M = 0.015, 0.04, 0.05, 0.05
T_AFTER_PUSH_S = 6.0  # Figs 9 and 10: from 6 s on (the rules come on at 5 s)


@dataclass(frozen=True)
class Row:
    figure: str
    paper: str
    ours: str
    tolerance: str


def paper_rows(run_dir: RunDir) -> list[Row]:
    def load(name: str) -> tuple[Scenario, Tracks]:
        return load_scenario(SCENARIOS / f"{name}.toml"), read_tracks(run_dir(name))

    rows = []
    sc, tr = load("paper_fig8")
    err = max(
        float(np.linalg.norm(late[:, 1:4] - late[:, 4:7], axis=1).max())
        for late in (_after(t, sc.settle_time_s) for t in tr.values())
    )
    rows.append(Row("Fig 8, no disturbance", "converges into the triangle",
                    f"every vehicle within {err * 1e3:.3f} mm of its reference after "
                    f"{sc.settle_time_s:g} s", _cm(FIG8_TOL_M)))  # fmt: skip
    sc, tr = load("paper_fig9a")
    v2 = tr[2]
    y_min = float(_after(v2, T_AFTER_PUSH_S)[:, 2].min())
    final = abs(float(v2[-1, 2] - v2[-1, 5]))
    rows.append(Row("Fig 9(a), step on vehicle 2, free", "dips to ry = 3.40 m, recovers",
                    f"{y_min:.3f} m at {push_n(sc):g} N, recovers to {final * 1e3:.3f} mm",
                    f"must cross {3.45 - FIG9B_TOL_M:g}"))  # fmt: skip
    sc, tr = load("paper_fig9b")
    y_min = float(_after(tr[2], T_AFTER_PUSH_S)[:, 2].min())
    d = rule_d_m(sc, 2)
    rows.append(Row(f"Fig 9(b), `D = [0 {d:g} 0]`", "stays >= 3.45 m",
                    f"{y_min:.4f} m at {push_n(sc):g} N", _cm(FIG9B_TOL_M)))  # fmt: skip
    sc, tr = load("paper_fig9b_paper_force")
    y_min = float(_after(tr[2], T_AFTER_PUSH_S)[:, 2].min())
    bound = float(tr[1][0, 5]) + d  # vehicle 1's reference y + D
    note = " (bound never reached)" if y_min > bound else ""
    rows.append(Row(f"Fig 9(b) at the paper's {push_n(sc):g} N", "—", f"{y_min:.3f} m{note}",
                    _cm(FIG9B_TOL_M)))  # fmt: skip
    sc, on = load("paper_fig10")
    _, free = load("paper_fig10_free")
    sep_on = y_separation_m(on[1], on[2], T_AFTER_PUSH_S)
    sep_free = y_separation_m(free[1], free[2], T_AFTER_PUSH_S)
    d = rule_d_m(sc, 1)
    rows.append(Row(f"Fig 10, `D = [0 {d:g} 0]`", f"1-2 distance >= {d:g} m",
                    f"{sep_on:.4f} m; free twin {sep_free:.3f} m",
                    f"{_cm(FIG10_TOL_M)}; free must be < {d - 0.2:g}"))  # fmt: skip
    sc, on = load("paper_fig11")
    _, free = load("paper_fig11_free")
    seps = {p: y_separation_m(on[p[0]], on[p[1]], 0.0) for p in ((1, 2), (1, 3), (2, 3))}
    free13 = y_separation_m(free[1], free[3], 0.0)
    d = rule_d_m(sc, 1)
    pairs = ", ".join(f"{a}-{b} {s:.3f}" for (a, b), s in seps.items())
    rows.append(Row(f"Fig 11, vehicle 3 pushed, `D = {d:g}`", f"every pair >= {d:g} m",
                    f"{pairs} m; free twin 1-3 {free13:.3f} m",
                    f"{_cm(FIG11_TOL_M)}; free must be < {d - 0.1:g}"))  # fmt: skip
    return rows


def paper_table(run_dir: RunDir) -> str:
    lines = ["| figure | paper | ours | tolerance |", "| --- | --- | --- | --- |"]
    lines += [f"| {r.figure} | {r.paper} | {r.ours} | {r.tolerance} |" for r in paper_rows(run_dir)]
    return "\n".join(lines) + "\n"


PAPER_SCENARIOS = (
    "paper_fig8", "paper_fig9a", "paper_fig9b", "paper_fig9b_paper_force", "paper_fig10",
    "paper_fig10_free", "paper_fig11", "paper_fig11_free",
)  # fmt: skip


def offline_runs(root: Path, reuse: Path | None = None) -> RunDir:
    """A RunDir that runs each scenario once, reproducibly, under ``root`` (or takes
    ``reuse/<name>`` when it has a telemetry.csv)."""
    from mavformation.scenario.offline import run_scenario

    done: dict[str, Path] = {}

    def run_dir(name: str) -> Path:
        if name not in done:
            if reuse is not None and (reuse / name / "telemetry.csv").exists():
                done[name] = reuse / name
            else:
                out = root / name
                run_scenario(load_scenario(SCENARIOS / f"{name}.toml"), out,
                             record_timing=False, plots=False)  # fmt: skip
                done[name] = out
        return done[name]

    return run_dir


# --- layout -----------------------------------------------------------------------------------

LAYOUT_DIRS = ("mavformation", "sim_vehicles", "mavlink_common", "tools", "tests", "docs")
# Folders that are not packages, or packages without a docstring.
FOLDERS = {
    "tools": "scripts: benchmarks, sweeps, fuzzing, formations, these tables",
    "tools/scenarios": "scenario files (docs/scenarios.md)",
    "tests": "the test suite (`make test`); offline checks at the top",
    "tests/adapters": "the MAVLink and Zenoh adapters on real sockets and sessions",
    "tests/core": "the pure controller, and the purity of core and physics",
    "tests/integration": "real processes: vehicles, agents, routers, the launcher",
    "tests/launch": "the launcher's plan and supervisor",
    "tests/identify": "mavformation identify: the fit, and against a real sim-vehicles",
    "tests/shared": "connection URLs and byte links on real sockets and a pseudo-terminal",
    "tests/mission": "the mission state machine on the shipped fakes",
    "tests/real_autopilots": "opt-in: PX4 SIH and ArduCopter SITL (MAVFORMATION_*_BIN)",
    "tools/sweeps": "sweep specs (docs/sweeps.md)",
    "tests/simulator": "the simulated autopilot: physics and MAVLink",
    "docs": "specifications and design notes",
    "docs/figures": "plots of the paper runs",
}


def _summary(path: Path) -> str:
    """The first sentence of a module's or package's docstring ('' if none)."""
    try:
        doc = ast.get_docstring(ast.parse(path.read_text()))
    except (SyntaxError, OSError):
        return ""
    first = (doc or "").strip().split("\n\n")[0].replace("\n", " ")
    m = re.match(r"(.+?\.)(\s|$)", first)
    text = (m.group(1) if m else first).rstrip(":.").replace("``", "`")
    if len(text) > 80:  # the head of a long one: up to its first colon, semicolon or bracket
        head, *rest = re.split(r": |; | \(", text, maxsplit=1)
        text = rest[0] if head == path.parent.name and rest else head  # "pkg: what it is"
    return text


def layout_table(repo: Path = REPO) -> str:
    """One row per package or folder: what it is (its docstring) and what it holds."""
    lines = ["| where | what | holds |", "| --- | --- | --- |"]
    for top in LAYOUT_DIRS:
        for d in sorted([repo / top, *(p for p in (repo / top).rglob("*") if p.is_dir())]):
            rel = d.relative_to(repo).as_posix()
            if any(part.startswith((".", "__")) for part in d.relative_to(repo).parts):
                continue
            if top == "docs":
                items = sorted(p.name for p in d.iterdir() if p.suffix == ".md")
            elif rel in ("tools/scenarios", "tools/sweeps"):
                items = sorted(p.stem for p in d.glob("*.toml"))
            else:
                items = sorted(p.stem for p in d.glob("*.py") if p.name != "__init__.py")
            init = d / "__init__.py"
            what = (_summary(init) if init.exists() else "") or FOLDERS.get(rel, "")
            if not items and not what:
                continue
            lines.append(f"| `{rel}/` | {what} | {', '.join(items)} |")
    return "\n".join(lines) + "\n"


# --- README sections ----------------------------------------------------------------------------


def replace_section(text: str, name: str, body: str) -> str:
    begin, end = f"<!-- docs-tables:{name} begin -->", f"<!-- docs-tables:{name} end -->"
    i, j = text.find(begin), text.find(end)
    if i < 0 or j < i:
        raise ValueError(f"README.md: markers {begin} ... {end} not found (in that order)")
    return text[: i + len(begin)] + "\n" + body + text[j:]


def section(text: str, name: str) -> str:
    begin, end = f"<!-- docs-tables:{name} begin -->", f"<!-- docs-tables:{name} end -->"
    i, j = text.find(begin), text.find(end)
    if i < 0 or j < i:
        raise ValueError(f"README.md: markers {begin} ... {end} not found (in that order)")
    return text[i + len(begin) + 1 : j]


BENCH_JSON = REPO / "docs" / "bench.json"


def bench_table() -> str:
    """The targets table of the committed docs/bench.json (one `make bench` run)."""
    import json

    sys.path.insert(0, str(REPO / "tools"))
    from bench_targets import targets_table

    return targets_table(json.loads(BENCH_JSON.read_text()))


SPEED_MD = REPO / "docs" / "speed.md"


def speed_table() -> str:
    """docs/speed.md's figures from the committed docs/bench.json."""
    import json

    sys.path.insert(0, str(REPO / "tools"))
    from bench_targets import speed_table as table

    return table(json.loads(BENCH_JSON.read_text()))


def render(text: str, run_dir: RunDir) -> str:
    text = replace_section(text, "paper", paper_table(run_dir))
    text = replace_section(text, "bench", bench_table())
    return replace_section(text, "layout", layout_table())


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("--runs", type=Path, help="reuse DIR/<scenario>/ run directories")
    p.add_argument("--check", action="store_true", help="compare only; exit 1 if different")
    p.add_argument("--readme", type=Path, default=README)
    a = p.parse_args(argv)
    text = a.readme.read_text()
    with tempfile.TemporaryDirectory(prefix="docs_tables_") as tmp:
        new = render(text, offline_runs(Path(tmp), a.runs))
    speed = SPEED_MD.read_text()
    new_speed = replace_section(speed, "speed", speed_table())
    if a.check:
        if new != text or new_speed != speed:
            print(f"{a.readme} or {SPEED_MD}: generated sections out of date (make docs-tables)")
            return 1
        return 0
    if new != text:
        a.readme.write_text(new)
        print(f"{a.readme}: generated sections rewritten")
    if new_speed != speed:
        SPEED_MD.write_text(new_speed)
        print(f"{SPEED_MD}: generated section rewritten")
    return 0


if __name__ == "__main__":
    sys.exit(main())
