"""`mavformation scenario run` end to end: wall time per tree (A/B, interleaved) and its phases.

    .venv/bin/python tools/bench_e2e.py --runs 5 --trees /tmp/base .   # A/B, interleaved
    .venv/bin/python tools/bench_e2e.py --phases                        # where the wall time goes

Each timed run is a fresh ``python -m mavformation.cli scenario run SCENARIO --quiet`` (with and
without ``--no-plots``) with the tree on PYTHONPATH, its bytecode compiled first (as
bench_targets.end_to_end does), so a tree made by ``git archive REV | tar -x -C DIR`` runs its
own code with this venv's packages. The rounds alternate the trees, so a change of the
machine's load falls on both. ``--phases`` runs the command in this process with timers around
its parts (imports, parser, scenario, flight, summary, the plots' wait, the view
writer's wait) and prints the CPU time of the children (the plot and view-writer processes).
"""

from __future__ import annotations

import argparse
import contextlib
import io
import json
import os
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "tools"))
from bench_targets import compile_bytecode  # noqa: E402

SCENARIO = ROOT / "tools" / "scenarios" / "paper_fig9b.toml"


def timed_run(tree: Path, scenario: Path, out: Path, plots: bool) -> tuple[float, float]:
    """Wall seconds of one fresh `scenario run` with ``tree``'s code, and the CPU seconds of
    it and its children (the plot and view-writer processes)."""
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join(p for p in (str(tree), env.get("PYTHONPATH")) if p)
    cmd = [sys.executable, "-m", "mavformation.cli", "scenario", "run", str(scenario)]
    cmd += ["--out", str(out), "--quiet", *([] if plots else ["--no-plots"])]
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    subprocess.run(cmd, check=True, capture_output=True, cwd=tree, env=env)
    wall = time.perf_counter() - t0
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = after.ru_utime + after.ru_stime - before.ru_utime - before.ru_stime
    return wall, cpu


def ab(trees: list[Path], scenario: Path, runs: int) -> dict[str, dict[str, Any]]:
    for tree in trees:
        compile_bytecode(tree)
    walls: dict[str, dict[str, list[tuple[float, float]]]] = {
        str(t): {"plots": [], "no_plots": []} for t in trees
    }
    with tempfile.TemporaryDirectory(prefix="bench_e2e_") as tmp:
        for k in range(runs):
            for tree in trees:
                for mode in ("plots", "no_plots"):
                    out = Path(tmp) / f"r{k}"
                    walls[str(tree)][mode].append(timed_run(tree, scenario, out, mode == "plots"))
    res: dict[str, dict[str, Any]] = {}
    for tree, modes in walls.items():
        res[tree] = {
            m: {
                "best_s": round(min(x[0] for x in w), 3),
                "median_s": round(statistics.median(x[0] for x in w), 3),
                "median_cpu_s": round(statistics.median(x[1] for x in w), 3),
            }
            for m, w in modes.items()
        }
    return res


def phases(scenario: Path, extra: list[str]) -> dict[str, Any]:
    """The command's parts timed in this process (see module docstring), s."""
    marks: list[tuple[str, float]] = []
    t_start = time.perf_counter()

    def mark(name: str) -> None:
        marks.append((name, time.perf_counter()))

    import mavformation.cli.main as cli  # noqa: I001  (the imports are a phase)

    mark("import cli")
    import mavformation.scenario.offline as off
    import mavformation.view.cli as view_cli

    mark("import runner")

    def timed(obj: Any, name: str, label: str, before: str | None = None) -> None:
        f = getattr(obj, name)

        def wrapper(*a: Any, **k: Any) -> Any:
            if before is not None:
                mark(before)
            r = f(*a, **k)
            mark(label)
            return r

        setattr(obj, name, wrapper)

    timed(cli, "load_scenario", "parser + scenario")
    timed(view_cli, "offline_session", "view writer start")
    timed(off, "SwarmStep", "agents, airframes, QPs built")
    timed(off, "read_tracks", "telemetry.csv read back", before="flight + telemetry written")
    timed(off, "build_report", "summary.json")
    timed(off.PlotJob, "draw", "wait for the plots")
    argv = ["scenario", "run", str(scenario), "--out", "", "--quiet", *extra]
    with tempfile.TemporaryDirectory(prefix="bench_e2e_") as tmp:
        argv[4] = str(Path(tmp) / "run")
        with contextlib.redirect_stdout(io.StringIO()), contextlib.redirect_stderr(io.StringIO()):
            cli.main(argv)
    mark("wait for the view writer, exit")
    out: dict[str, Any] = {}
    prev = t_start
    for name, t in marks:
        out[name] = round(t - prev + out.get(name, 0.0), 3)
        prev = t
    out["total"] = round(prev - t_start, 3)
    own = resource.getrusage(resource.RUSAGE_SELF)
    kids = resource.getrusage(resource.RUSAGE_CHILDREN)
    out["cpu_s"] = {
        "this process": round(own.ru_utime + own.ru_stime, 3),
        "children (plots, view writer)": round(kids.ru_utime + kids.ru_stime, 3),
    }
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--scenario", type=Path, default=SCENARIO)
    ap.add_argument("--runs", type=int, default=3)
    ap.add_argument("--trees", nargs="+", type=Path, default=[ROOT], metavar="DIR")
    ap.add_argument(
        "--phases", nargs=argparse.REMAINDER, metavar="FLAG",
        help="time the parts of one run in this process (its flags: --no-plots ...)",
    )  # fmt: skip
    a = ap.parse_args()
    load = round(os.getloadavg()[0], 1)
    if a.phases is not None:
        res: dict[str, Any] = phases(a.scenario.resolve(), a.phases)
    else:
        res = ab([t.resolve() for t in a.trees], a.scenario.resolve(), a.runs)
    print(json.dumps({"load_avg_1min_start": load, **res,
                      "load_avg_1min_end": round(os.getloadavg()[0], 1)}, indent=2))  # fmt: skip
    return 0


if __name__ == "__main__":
    sys.exit(main())
