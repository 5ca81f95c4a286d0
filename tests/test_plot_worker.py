"""The run's plots from the child process (mavformation/scenario/plot_worker.py): drawn after the
telemetry is closed, errors reported with the run directory, nothing left running."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import pytest

from mavformation.scenario.load import load_scenario
from mavformation.scenario.offline import run_scenario
from mavformation.scenario.plot_worker import PlotError, PlotJob

SCENARIOS = Path(__file__).resolve().parent.parent / "tools" / "scenarios"
PNG = b"\x89PNG\r\n\x1a\n"


def test_a_run_with_plots_writes_the_three_pngs(tmp_path: Path) -> None:
    sc = load_scenario(SCENARIOS / "paper_fig8.toml")
    sc = dataclasses.replace(sc, duration_s=0.5, settle_time_s=0.2)
    run_scenario(sc, tmp_path, record_timing=False, plots=True)
    for name in ("trajectories_xy.png", "separation.png", "position_time.png"):
        data = (tmp_path / name).read_bytes()
        assert data.startswith(PNG) and len(data) > 10_000, name


def test_a_failed_draw_names_the_run_directory(tmp_path: Path) -> None:
    job = PlotJob.start()
    with pytest.raises(PlotError, match=str(tmp_path.name)):
        job.draw(tmp_path)  # no scenario.toml, no telemetry.csv


def test_cancel_stops_the_child(tmp_path: Path) -> None:
    job = PlotJob.start()
    job.cancel()
    assert not job.running
    assert not any(tmp_path.iterdir())


def test_the_forked_figures_are_those_drawn_in_turn(tmp_path: Path) -> None:
    """The worker draws each figure in its own forked process from the runner's tracks: the
    same PNG bytes as report.plot drawing them one after the other in this process."""
    from mavformation.scenario.report import FIGURES, build_report, read_tracks

    sc = load_scenario(SCENARIOS / "paper_fig9b.toml")
    sc = dataclasses.replace(sc, duration_s=1.0, settle_time_s=0.5, disturbances=())
    run_scenario(sc, tmp_path / "worker", record_timing=False, plots=True)
    alone = tmp_path / "alone"
    alone.mkdir()
    (alone / "telemetry.csv").write_bytes((tmp_path / "worker" / "telemetry.csv").read_bytes())
    build_report(alone, sc, plots=True, tracks=read_tracks(alone / "telemetry.csv"))
    for name in FIGURES:
        png = (tmp_path / "worker" / f"{name}.png").read_bytes()
        assert png.startswith(PNG)
        assert png == (alone / f"{name}.png").read_bytes(), name
