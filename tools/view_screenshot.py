"""docs/figures/paper_fig11_view.png: the paper's Fig 11 replayed in rerun's web viewer, taken by
headless Chromium (Debian's chromium, software rasterizer). The flight is Fig 11 up to t = 12 s
(mid-push: the force on vehicle 3 acts from 8 to 14 s), so the viewer opens at that time.

    .venv/bin/python tools/view_screenshot.py [--out docs/figures/paper_fig11_view.png]
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

from mavformation.scenario.load import load_scenario
from mavformation.scenario.offline import run_scenario
from mavformation.view.browser import chromium
from mavformation.view.offline import RRD_NAME, OfflineView
from mavformation.view.web_check import check_web_viewer

ROOT = Path(__file__).resolve().parents[1]


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default=str(ROOT / "docs" / "figures" / "paper_fig11_view.png"))
    ap.add_argument("--until-s", type=float, default=12.0)
    ap.add_argument("--settle-s", type=float, default=20.0, help="wait for frames, s")
    ap.add_argument("--timeout-s", type=float, default=900.0, help="longest wait for the load, s")
    args = ap.parse_args()
    exe = chromium()
    if exe is None:
        print("error: no chromium on PATH (apt-get install chromium)", file=sys.stderr)
        return 2
    sc = load_scenario(ROOT / "tools" / "scenarios" / "paper_fig11.toml",
                       [f"duration_s={args.until_s}"])  # fmt: skip
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp)
        view = OfflineView(sc, out / RRD_NAME, recording_id="paper_fig11")
        try:
            run_scenario(sc, out, plots=False, record_timing=False, observe=view)
        finally:
            view.close()
        if view.failed is not None:
            print(f"error: the recording failed: {view.failed}", file=sys.stderr)
            return 1
        res = check_web_viewer(out / RRD_NAME, exe, screenshot=Path(args.out),
                               settle_s=args.settle_s, min_entities=48, timeout_s=args.timeout_s,
                               shoot_on_timeout=True)  # fmt: skip
    print(f"viewer started after {res.started_s:.1f} s, recording loaded after "
          f"{res.loaded_s:.1f} s, {sum(1 for e in res.entities.values() if e.rows)} entities; "
          f"console errors: {res.errors or 'none'}")  # fmt: skip
    print(f"screenshot: {args.out}")
    return 0 if not res.errors else 1


if __name__ == "__main__":
    sys.exit(main())
