"""SHA-256 of telemetry.csv of reproducible offline runs: the record that speed work keeps bytes.

    .venv/bin/python tools/telemetry_digests.py --out tests/data/telemetry_sha256.json

Each case is a scenario of tools/scenarios and its --set items. tests/test_telemetry_digests.py
checks that the runner of today still writes these bytes. Record them again only from a commit
whose runner is known good (the file names the commit it was recorded from), and only when the
change of bytes is meant (a change of the control law, or of this machine's BLAS).
"""

from __future__ import annotations

import argparse
import hashlib
import json
import subprocess
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
SCENARIOS = ROOT / "tools" / "scenarios"

PAPER = (
    "paper_fig8",
    "paper_fig9a",
    "paper_fig9b",
    "paper_fig9b_paper_force",
    "paper_fig10",
    "paper_fig10_free",
    "paper_fig11",
    "paper_fig11_free",
)
# Beyond the paper files: the exact solver, and the px4 profile (`--profile px4`'s --set items).
EXTRA = ("paper_fig9b@daqp", "paper_fig9b@px4")


def case_sets(case: str) -> tuple[str, tuple[str, ...]]:
    """A case name -> (scenario name, --set items)."""
    from mavformation.scenario.load import profile_overrides

    name, _, extra = case.partition("@")
    if extra == "daqp":
        return name, ("controller.solver=daqp",)
    if extra:
        return name, profile_overrides(extra)
    return name, ()


def digest(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def run_case(case: str, out_dir: Path) -> Path:
    """Fly ``case`` reproducibly (no wall-clock timings, no plots); its telemetry.csv."""
    from mavformation.scenario.load import load_scenario
    from mavformation.scenario.offline import run_scenario

    name, sets = case_sets(case)
    run_scenario(
        load_scenario(SCENARIOS / f"{name}.toml", list(sets)),
        out_dir,
        record_timing=False,
        plots=False,
    )
    return out_dir / "telemetry.csv"


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, required=True)
    args = ap.parse_args()
    commit = subprocess.run(
        ["git", "-C", str(ROOT), "rev-parse", "HEAD"], capture_output=True, text=True, check=True
    ).stdout.strip()
    out: dict[str, object] = {"recorded_from": commit, "sha256": {}}
    with tempfile.TemporaryDirectory() as tmp:
        for case in (*PAPER, *EXTRA):
            sha = digest(run_case(case, Path(tmp) / case))
            out["sha256"][case] = sha  # type: ignore[index]
            print(case, sha, flush=True)
    args.out.write_text(json.dumps(out, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
