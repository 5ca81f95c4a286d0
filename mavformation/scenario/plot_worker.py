"""A run's plots drawn beside it: a child process imports matplotlib while the run flies.

``PlotJob.start()`` at the start of a run spawns ``python -m mavformation.scenario.plot_worker
FIGURE..``, which imports matplotlib and the report and draws a throwaway figure (fonts, PIL's
PNG writer: the first figure's one-off costs) while the swarm flies, then waits on stdin for the
run: ``PlotJob.draw(run_dir, scenario, tracks)`` sends the directory with its scenario and its
telemetry.csv as the runner read it (``report.read_tracks``: the same arrays the child would
read), once telemetry.csv is closed, so the plots never hold up the telemetry. The child then
draws its figures in parallel, one forked process per figure (fork after the imports costs a
few milliseconds), and prints their paths. ``draw(run_dir)`` alone makes the child read the
directory as ``mavformation report`` does (scenario.toml, telemetry.csv).
"""

from __future__ import annotations

import os
import pickle
import subprocess
import sys
import traceback
from pathlib import Path
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from mavformation.scenario.report import Track
    from mavformation.scenario.schema import Scenario

DRAW_TIMEOUT_S = 300.0  # a 250-vehicle run's plots take tens of seconds


class PlotError(RuntimeError):
    """The plot process failed; the message carries its error output."""


class PlotJob:
    """The child process that draws one run directory's plots (see module docstring)."""

    def __init__(self, proc: subprocess.Popen[bytes]) -> None:
        self._proc = proc

    @classmethod
    def start(cls) -> PlotJob:
        proc = subprocess.Popen(
            [sys.executable, "-m", "mavformation.scenario.plot_worker"],
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
        )
        return cls(proc)

    def draw(
        self,
        run_dir: Path,
        scenario: Scenario | None = None,
        tracks: dict[int, Track] | None = None,
    ) -> list[Path]:
        """Draw ``run_dir``'s plots (its telemetry.csv complete; ``scenario`` and ``tracks``:
        as read from it, else the child reads them); the PNG paths written."""
        payload = pickle.dumps((str(run_dir.resolve()), scenario, tracks), protocol=5)
        proc = self._proc
        try:
            out, err = proc.communicate(payload, timeout=DRAW_TIMEOUT_S)
        except subprocess.TimeoutExpired:
            self.cancel()
            raise PlotError(f"{run_dir}: plots not drawn within {DRAW_TIMEOUT_S:.0f} s") from None
        if proc.returncode != 0:
            why = err.decode(errors="replace").strip() or f"exit status {proc.returncode}"
            raise PlotError(f"{run_dir}: plots failed: {why}")
        return [Path(p) for p in out.decode().splitlines() if p]

    @property
    def running(self) -> bool:
        return self._proc.poll() is None

    def cancel(self) -> None:
        """Stop the child without drawing (the run failed)."""
        if self._proc.poll() is None:
            self._proc.kill()
        self._proc.communicate()


def warm_up() -> None:
    """One small figure drawn to PNG in memory: the fonts, the text layout and PIL's PNG
    writer are loaded before the run's figures need them (their bytes do not depend on it)."""
    import io

    import matplotlib.pyplot as plt

    from mavformation.scenario.report import PNG_OPTIONS

    fig, ax = plt.subplots(figsize=(2, 2))
    ax.plot([0.0, 1.0], [0.0, 1.0], label="warm-up")
    ax.set_title("warm-up")
    ax.legend()
    fig.savefig(io.BytesIO(), format="png", **PNG_OPTIONS)
    plt.close(fig)


def draw_forked(figures: tuple[str, ...], draw_one: Any) -> list[str]:
    """``draw_one(name)`` for every figure, each but the first in a forked child, all at once;
    the failures' messages (a child's traceback goes to stderr)."""
    pids = {}
    for name in figures[1:]:
        pid = os.fork()
        if pid == 0:  # the child: draw, and leave without the parent's exit handlers
            code = 1
            try:
                draw_one(name)
                code = 0
            except BaseException:
                traceback.print_exc()
            finally:
                sys.stderr.flush()
                os._exit(code)
        pids[pid] = name
    errors = []
    if figures:
        try:
            draw_one(figures[0])
        except Exception as exc:
            errors.append(f"{figures[0]}: {exc!r}")
    for pid, name in pids.items():
        _, status = os.waitpid(pid, 0)
        if os.waitstatus_to_exitcode(status) != 0:
            errors.append(f"{name}: exit status {os.waitstatus_to_exitcode(status)}")
    return errors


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
    warm_up()
    data = sys.stdin.buffer.read()
    if not data:  # cancelled before the run ended
        return 0
    line, scenario, tracks = pickle.loads(data)
    run_dir = Path(line)
    if scenario is None:
        scenario = load_scenario(run_dir / "scenario.toml")
    if tracks is None:
        tracks = read_tracks(run_dir / "telemetry.csv")
    grid = on_grid(tracks, scenario)
    errors = draw_forked(figures, lambda name: plot(tracks, scenario, run_dir, grid, (name,)))
    if errors:
        print(f"plots failed: {'; '.join(errors)}", file=sys.stderr)
        return 1
    for name in figures:
        print(run_dir / f"{name}.png")
    return 0


if __name__ == "__main__":
    status = main()
    sys.stdout.flush()
    sys.stderr.flush()
    # The PNGs are closed and their paths sent: skip the interpreter's teardown of matplotlib's
    # modules, which the runner would otherwise wait for (about as long as drawing a figure).
    os._exit(status)
