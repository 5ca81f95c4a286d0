"""Instructions per agent step, counted by valgrind's callgrind: robust on a loaded machine, where
a timing is mostly the scheduler's.

    .venv/bin/python tools/bench_instr.py [--base DIR]    (or: tools/bench.py --only instr)

The step is ``tools/bench.py``'s ``mpc_step`` flight (6 neighbours 2 m to the side, paper settings),
its inputs built before the loop so that only ``FormationAgent.step`` is counted: the count of
``STEPS_LONG`` steps minus that of ``STEPS_SHORT``, each in a fresh process (imports and setup
cancel), over the difference in steps. ``--base DIR``: the same count for another tree of the
project (e.g. ``git archive <commit> | tar -x -C DIR``), run with DIR first on PYTHONPATH.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import shutil
import subprocess
import sys
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
STEPS_SHORT, STEPS_LONG = 100, 600

_HARNESS = """
import sys
import numpy as np
from mavformation.agent.control import AgentConfig, FormationAgent
from mavformation.agent.ports import NeighbourState, OwnState
from mavformation.core.formation import VirtualStructure
from mavformation.core.params import CollisionRule, Formation, FormationSlot, MpcConfig
nb, solver, steps = int(sys.argv[1]), sys.argv[2], int(sys.argv[3])
cfg = MpcConfig(solver=solver)
structure = VirtualStructure(Formation(slots=(FormationSlot(1, (0.0, 0.0, 0.0)),)))
rules = tuple(CollisionRule(j + 2, (0.0, 1.0, 0.0)) for j in range(nb))
agent = FormationAgent(AgentConfig(1, cfg, rules), structure)
pos, vel = np.array([0.0, 2.0, 2.0]), np.array([0.5, 0.0, 0.0])
ins = []
for k in range(steps):
    t = k * cfg.ts_s
    side = 1.0 if k % 2 else -1.0
    nbs = {j + 2: NeighbourState(j + 2, t, np.array([t * 0.5 + j, 2.0 + side * (1.2 + 0.05 * j),
                                 2.0]), vel, k) for j in range(nb)}
    ins.append((OwnState(t, pos + np.array([0.5 * t, 0.002 * np.sin(k / 7), 0.0]), vel, k), nbs))
for own, nbs in ins:
    agent.step(own, nbs)
"""


def _collected(tree: Path | None, n_neighbours: int, solver: str, steps: int) -> int:
    env = dict(os.environ)
    if tree is not None:
        env["PYTHONPATH"] = str(tree) + os.pathsep + env.get("PYTHONPATH", "")
    cmd = ["valgrind", "--tool=callgrind", "--callgrind-out-file=/dev/null", sys.executable]
    cmd += ["-c", _HARNESS, str(n_neighbours), solver, str(steps)]
    # cwd: ``-c`` puts it first on sys.path, before PYTHONPATH: the tree counted is the cwd's.
    cwd = tree if tree is not None else ROOT
    out = subprocess.run(cmd, env=env, cwd=cwd, capture_output=True, text=True, check=True).stderr
    m = re.search(r"Collected : (\d+)", out)
    if m is None:
        raise RuntimeError(f"callgrind printed no count:\n{out[-2000:]}")
    return int(m.group(1))


def instructions_per_step(tree: Path | None, n_neighbours: int, solver: str) -> int:
    long = _collected(tree, n_neighbours, solver, STEPS_LONG)
    short = _collected(tree, n_neighbours, solver, STEPS_SHORT)
    return round((long - short) / (STEPS_LONG - STEPS_SHORT))


def bench_instr(
    base: Path | None = None, solvers: tuple[str, ...] = ("osqp", "daqp")
) -> dict[str, object]:
    """{"this_tree": {"osqp/6": n, ...}, "base": {...} (with ``base``)}; the trees are counted
    side by side (two processes: a count does not depend on the load)."""
    if shutil.which("valgrind") is None:
        return {"skipped": "valgrind not installed"}
    trees: list[tuple[str, Path | None]] = [("this_tree", None)]
    if base is not None:
        trees.append(("base", base))
    out: dict[str, object] = {"steps": [STEPS_SHORT, STEPS_LONG]}
    with ThreadPoolExecutor(len(trees)) as pool:
        jobs = {
            label: {f"{s}/6": pool.submit(instructions_per_step, tree, 6, s) for s in solvers}
            for label, tree in trees
        }
        for label, counts in jobs.items():
            out[label] = {k: f.result() for k, f in counts.items()}
    if base is not None:
        out["base_dir"] = str(base)
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--base", type=Path, help="another tree of the project to count the same way")
    ap.add_argument("--solvers", nargs="+", default=["osqp", "daqp"], choices=["osqp", "daqp"])
    args = ap.parse_args()
    print(json.dumps(bench_instr(args.base, tuple(args.solvers)), indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
