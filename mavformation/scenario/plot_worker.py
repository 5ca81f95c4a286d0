"""A run's plots drawn beside it: a child process imports matplotlib while the run flies.

``PlotJob.start()`` at the start of a run spawns ``python -m mavformation.scenario.plot_worker
FIGURE..`` per share of the figures (one child for all three: two import matplotlib twice,
docs/speed.md), which imports matplotlib and the report while the swarm flies and then waits for one
line on stdin: a run directory. ``PlotJob.draw(run_dir)`` sends it once telemetry.csv is closed, so
the plots never hold up the telemetry, and waits for the PNGs. A child reads the directory as
``mavformation report`` does (scenario.toml, telemetry.csv).
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

DRAW_TIMEOUT_S = 300.0  # a 250-vehicle run's plots take tens of seconds
SHARES = (("position_time", "trajectories_xy", "separation"),)  # report.FIGURES, per child


class PlotError(RuntimeError):
    """The plot process failed; the message carries its error output."""


class PlotJob:
    """Child processes that draw one run directory's plots (see module docstring)."""

    def __init__(self, procs: list[subprocess.Popen[str]]) -> None:
        self._procs = procs

    @classmethod
    def start(cls) -> PlotJob:
        procs = [
            subprocess.Popen(
                [sys.executable, "-m", "mavformation.scenario.plot_worker", *share],
                stdin=subprocess.PIPE,
                stdout=subprocess.PIPE,
                stderr=subprocess.PIPE,
                text=True,
            )
            for share in SHARES
        ]
        return cls(procs)

    def draw(self, run_dir: Path) -> list[Path]:
        """Draw ``run_dir``'s plots (its telemetry.csv complete); the PNG paths written."""
        line = f"{run_dir.resolve()}\n"
        for proc in self._procs:  # every child starts drawing before any is waited for
            assert proc.stdin is not None
            proc.stdin.write(line)
            proc.stdin.flush()  # communicate() closes it
        paths: list[Path] = []
        errors = []
        for proc in self._procs:
            try:
                out, err = proc.communicate(timeout=DRAW_TIMEOUT_S)
            except subprocess.TimeoutExpired:
                self.cancel()
                raise PlotError(
                    f"{run_dir}: plots not drawn within {DRAW_TIMEOUT_S:.0f} s"
                ) from None
            if proc.returncode != 0:
                errors.append(err.strip() or f"exit status {proc.returncode}")
            paths += [Path(p) for p in out.splitlines() if p]
        if errors:
            raise PlotError(f"{run_dir}: plots failed: {'; '.join(errors)}")
        return paths

    @property
    def running(self) -> bool:
        return any(proc.poll() is None for proc in self._procs)

    def cancel(self) -> None:
        """Stop the children without drawing (the run failed)."""
        for proc in self._procs:
            if proc.poll() is None:
                proc.kill()
            proc.communicate()


def main() -> int:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot  # noqa: F401  (the slow import, done while the run flies)

    from mavformation.scenario.load import load_scenario
    from mavformation.scenario.report import FIGURES, on_grid, plot, read_tracks

    figures = tuple(sys.argv[1:]) or FIGURES
    unknown = [f for f in figures if f not in FIGURES]
    if unknown:
        print(
            f"plot_worker: unknown figures {unknown} (known: {', '.join(FIGURES)})", file=sys.stderr
        )
        return 2
    line = sys.stdin.readline().strip()
    if not line:  # cancelled before the run ended
        return 0
    run_dir = Path(line)
    scenario = load_scenario(run_dir / "scenario.toml")
    tracks = read_tracks(run_dir / "telemetry.csv")
    for path in plot(tracks, scenario, run_dir, on_grid(tracks, scenario), figures):
        print(path)
    return 0


if __name__ == "__main__":
    sys.exit(main())
