"""A run's plots drawn beside it: a child process imports matplotlib while the run flies.

``PlotJob.start()`` at the start of a run spawns ``python -m mavformation.plot_worker``, which
imports matplotlib and the report (about as long as the imports of the run itself) and then
waits for one line on stdin: a run directory. ``PlotJob.draw(run_dir)`` sends it once
telemetry.csv is closed, so the plots never hold up the telemetry, and waits for the PNGs.
The child reads the directory as ``mavformation report`` does (scenario.toml, telemetry.csv).
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

DRAW_TIMEOUT_S = 300.0  # a 1000-vehicle run's plots take tens of seconds


class PlotError(RuntimeError):
    """The plot process failed; the message carries its error output."""


class PlotJob:
    """One child process that draws one run directory's plots (see module docstring)."""

    def __init__(self, proc: subprocess.Popen[str]) -> None:
        self._proc = proc

    @classmethod
    def start(cls) -> PlotJob:
        cmd = [sys.executable, "-m", "mavformation.plot_worker"]
        proc = subprocess.Popen(
            cmd, stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
        )
        return cls(proc)

    def draw(self, run_dir: Path) -> list[Path]:
        """Draw ``run_dir``'s plots (its telemetry.csv complete); the PNG paths written."""
        try:
            out, err = self._proc.communicate(f"{run_dir.resolve()}\n", timeout=DRAW_TIMEOUT_S)
        except subprocess.TimeoutExpired:
            self.cancel()
            raise PlotError(f"{run_dir}: plots not drawn within {DRAW_TIMEOUT_S:.0f} s") from None
        if self._proc.returncode != 0:
            raise PlotError(f"{run_dir}: plots failed: {err.strip() or self._proc.returncode}")
        return [Path(line) for line in out.splitlines() if line]

    @property
    def running(self) -> bool:
        return self._proc.poll() is None

    def cancel(self) -> None:
        """Stop the child without drawing (the run failed)."""
        if self._proc.poll() is None:
            self._proc.kill()
        self._proc.communicate()


def main() -> int:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot  # noqa: F401  (the slow import, done while the run flies)

    from mavformation.config import load_scenario
    from mavformation.report import on_grid, plot, read_tracks

    line = sys.stdin.readline().strip()
    if not line:  # cancelled before the run ended
        return 0
    run_dir = Path(line)
    scenario = load_scenario(run_dir / "scenario.toml")
    tracks = read_tracks(run_dir / "telemetry.csv")
    for path in plot(tracks, scenario, run_dir, on_grid(tracks, scenario)):
        print(path)
    return 0


if __name__ == "__main__":
    sys.exit(main())
