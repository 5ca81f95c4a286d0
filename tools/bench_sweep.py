"""CPU time per sweep case (issue 15: 1000 cases within an hour on 2 cores needs < 7.2 s each).

    .venv/bin/python tools/bench_sweep.py tools/sweeps/random_1000_halfspace.toml --cases 0-9
    .venv/bin/python tools/bench_sweep.py SPEC --cases 0,6 --base DIR   # DIR: another tree
    .venv/bin/python tools/bench_sweep.py SPEC --cases 0-5 --base DIR --doc docs/sweeps.md

Each case flies in a fresh process (``mavformation.sweep.cases.fly_case``, as a sweep worker
flies it), and its CPU time is the flight's thread time the sweep records (``cpu_s``) plus the
process's whole CPU time (imports and setup included). With ``--base`` the same cases fly on
the other tree too, interleaved case by case, so that the machine's load enters both alike; the
records (timings aside) must then be equal, and a difference is printed.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
BEGIN, END = "<!-- bench_sweep begin -->", "<!-- bench_sweep end -->"
TIMING_KEYS = {"wall_s", "cpu_s", "qp_p50_us", "qp_p99_us", "process_cpu_s"}

_CHILD = """
import json, sys, time
from mavformation.sweep.spec import load_sweep_spec
from mavformation.sweep.cases import FlyOptions, fly_case, sweep_cases
spec = load_sweep_spec(sys.argv[1])
opts = FlyOptions(spec.random, spec.recovery_window_s, spec.recovery_tol_m, None, spec.faults,
                  spec.crossings)
r = fly_case(sweep_cases(spec)[int(sys.argv[2])], opts)
r["process_cpu_s"] = round(time.process_time(), 3)
print(json.dumps(r, sort_keys=True))
"""


def fly(tree: Path, spec: Path, index: int) -> dict[str, object]:
    """One case in a fresh process of ``tree``'s code; its record."""
    env = dict(os.environ, PYTHONPATH=str(tree))
    out = subprocess.run(
        [sys.executable, "-c", _CHILD, str(spec), str(index)],
        env=env, cwd=tree, check=True, capture_output=True, text=True,
    )  # fmt: skip
    rec: dict[str, object] = json.loads(out.stdout.strip().splitlines()[-1])
    return rec


def parse_cases(text: str) -> list[int]:
    out: list[int] = []
    for part in text.split(","):
        lo, _, hi = part.partition("-")
        out += list(range(int(lo), int(hi or lo) + 1))
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description="CPU time per sweep case, optionally against a base")
    ap.add_argument("spec", type=Path)
    ap.add_argument("--cases", default="0-4", help="case indices: 0-9 or 0,3,6")
    ap.add_argument("--base", type=Path, help="another tree of the project to compare with")
    ap.add_argument("--doc", type=Path, help="write the table into this file between markers")
    args = ap.parse_args()
    if args.doc is not None and BEGIN not in args.doc.read_text():
        print(f"error: --doc {args.doc}: needs the lines {BEGIN!r} and {END!r}", file=sys.stderr)
        return 2
    spec = args.spec.resolve()
    trees = [("this", ROOT)] + ([("base", args.base.resolve())] if args.base else [])
    names = [n for n, _ in trees]
    load0 = os.getloadavg()[0]
    head = "| case | vehicles | " + " | ".join(
        f"{n}: flight CPU s | {n}: process CPU s" for n in names
    )
    rows = [head + (" | records equal |" if args.base else " |")]
    rows.append("|" + " --- |" * (2 + 2 * len(names) + bool(args.base)))
    sums = {n: [0.0, 0.0] for n in names}
    differ = 0
    cases = parse_cases(args.cases)
    for i in cases:
        recs = {}
        for name, tree in trees[::-1]:
            recs[name] = r = fly(tree, spec, i)
            sums[name][0] += float(r["cpu_s"])  # type: ignore[arg-type]
            sums[name][1] += float(r["process_cpu_s"])  # type: ignore[arg-type]
        cells = " | ".join(f"{recs[n]['cpu_s']} | {recs[n]['process_cpu_s']}" for n in names)
        same = ""
        if args.base:
            a, b = ({k: v for k, v in recs[n].items() if k not in TIMING_KEYS} for n in names)
            same = " yes |" if a == b else " NO |"
            differ += a != b
        rows.append(f"| {recs['this']['case']} | {recs['this'].get('vehicles')} | {cells} |{same}")
        print(rows[-1], flush=True)
    means = " | ".join(
        f"{sums[n][0] / len(cases):.2f} | {sums[n][1] / len(cases):.2f}" for n in names
    )
    rows.append(
        f"| mean | | {means} |" + (f" {len(cases) - differ}/{len(cases)} |" if args.base else "")
    )
    load1 = os.getloadavg()[0]
    text = "\n".join(rows) + (
        f"\n\n{args.spec.name}, cases {args.cases}; load average {load0:.1f} at the start, "
        f'{load1:.1f} at the end (2 cores). "flight": the thread time the sweep records '
        '(cpu_s); "process": the case\'s whole process (imports and setup included).\n'
    )
    print(text)
    if args.doc is not None:
        doc = args.doc.read_text()
        i, j = doc.index(BEGIN) + len(BEGIN), doc.index(END)
        args.doc.write_text(doc[:i] + "\n" + text + doc[j:])
    return 1 if differ else 0


if __name__ == "__main__":
    raise SystemExit(main())
