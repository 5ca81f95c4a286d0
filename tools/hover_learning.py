"""What the hover thrust learned in flight does on ArduCopter SITL (docs/agent_mavlink.md).

    tools/hover_learning.py --bin /work/sitl/ardupilot/build/sitl/bin/arducopter [--doc]

Flies tools/start_sync.py's three-vehicle ground start (a 12 s hover at the start positions)
twice: ``--hover-learning measure`` (the default: MOT_THST_HOVER flown, the learned value checked
and logged) and ``fly`` (the learned value flown). Reports per run the vertical error after 3 s
(mean, max |z - ref_z| from the agents' telemetry), MOT_THST_HOVER as read just before offboard
and the learned hover thrust (the agents' last "hover thrust learned in flight" line).
``--doc`` writes
docs/hover_learning.json and the table of docs/agent_mavlink.md between its ``hover-learning``
markers.
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import re
import sys
import time
from pathlib import Path
from typing import Any

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
sys.path.insert(0, str(REPO / "tools"))

from start_sync import measure  # noqa: E402

from mavformation.launch.autopilots import check_binary, ensure_netns  # noqa: E402

DOC_JSON = REPO / "docs" / "hover_learning.json"
DOC_MD = REPO / "docs" / "agent_mavlink.md"
DURATION_S = 12.0
RUNS = ("measure", "fly")
AFTER_S = 3.0  # the vertical error is taken from here on (learning needs settle_s + tau_s)
LEARNED = re.compile(
    r"hover thrust learned in flight ([0-9.]+) \(was [0-9.]+, parameter ([0-9.]+)\)"
)
PARAM = re.compile(r"MOT_THST_HOVER ([0-9.]+) at offboard")  # re-read just before offboard


def errors(out: Path) -> dict[str, Any]:
    z: dict[int, list[float]] = {}
    for path in sorted((out / "agents").glob("agent_*.csv")):
        with path.open() as fh:
            for row in csv.DictReader(fh):
                if float(row["t_s"]) >= AFTER_S:
                    z.setdefault(int(row["vehicle"]), []).append(
                        abs(float(row["z_m"]) - float(row["ref_z_m"])))  # fmt: skip
    learned, params = {}, {}
    for vid in sorted(z):
        text = (out / f"agent_{vid}.log").read_text(errors="replace")
        got = LEARNED.findall(text)
        learned[vid] = float(got[-1][0]) if got else None
        m = PARAM.search(text)
        params[vid] = float(m.group(1)) if m else None
    return {
        "z_err_mean_m": {v: round(sum(e) / len(e), 4) for v, e in z.items()},
        "z_err_max_m": {v: round(max(e), 4) for v, e in z.items()},
        "hover_learned": learned,
        "mot_thst_hover_at_offboard": params,
    }


def write_doc(res: dict[str, Any]) -> None:
    DOC_JSON.write_text(json.dumps(res, indent=1, sort_keys=True) + "\n")
    rows = [
        "| --hover-learning | MOT_THST_HOVER at offboard | learned in flight | flown | "
        "mean / max \\|z - ref_z\\| after 3 s [m] |",
        "| --- | --- | --- | --- | --- |",
    ]
    for run in RUNS:
        r = res[run]
        vids = sorted(r["z_err_max_m"], key=int)
        param = [str(r["mot_thst_hover_at_offboard"][v]) for v in vids]
        learned = [str(r["hover_learned"][v]) for v in vids]
        flown = learned if run == "fly" else param
        errs = [f"{r['z_err_mean_m'][v]} / {r['z_err_max_m'][v]}" for v in vids]
        rows.append(f"| {run} | {', '.join(param)} | {', '.join(learned)} | {', '.join(flown)} | "
                    f"{', '.join(errs)} |")  # fmt: skip
    rows.append(f"\nArduCopter SITL, three vehicles, {DURATION_S:g} s hover after a ground start; "
                f"measured {res['measured_utc']} UTC at load {res['load_1min']} (1 min) by "
                "`tools/hover_learning.py --doc`.")  # fmt: skip
    text = DOC_MD.read_text()
    block = "<!-- hover-learning begin -->\n" + "\n".join(rows) + "\n<!-- hover-learning end -->"
    pat = r"<!-- hover-learning begin -->.*?<!-- hover-learning end -->"
    new, n = re.subn(pat, lambda _m: block, text, flags=re.S)
    if n != 1:
        raise SystemExit(f"error: {DOC_MD}: no hover-learning markers")
    DOC_MD.write_text(new)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--bin", default=None, help="arducopter (or MAVFORMATION_ARDUCOPTER_BIN)")
    p.add_argument("--out", type=Path, default=REPO / "runs" / "hover_learning")
    p.add_argument("--doc", action="store_true")
    a = p.parse_args()
    b = check_binary(a.bin, "--bin", "MAVFORMATION_ARDUCOPTER_BIN").resolve()
    ensure_netns([sys.executable, *sys.argv])
    out = a.out.resolve()
    res: dict[str, Any] = {}
    for run in RUNS:
        args = ("--log-level", "INFO", "--hover-learning", run)
        measure("ardupilot-sitl", b, out / run, DURATION_S, args)
        res[run] = errors(out / run)
    res["load_1min"] = round(os.getloadavg()[0], 1)
    res["measured_utc"] = time.strftime("%Y-%m-%d %H:%M", time.gmtime())
    print(json.dumps(res))
    if a.doc:
        write_doc(res)


if __name__ == "__main__":
    main()
