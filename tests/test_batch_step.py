"""The offline runner's swarm step (scenario/batch_step.py) writes the bytes of agents stepping
one by one: telemetry.csv of a run with the agents' QPs solved together equals that of the same
run with every agent's own ``AgentLoop.act`` (a grid with neighbour motion bounds and the
dominant-axis rule, and the half-space rule, whose QPs carry their own row block)."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import pytest

from mavformation.scenario import batch_step
from mavformation.scenario.load import load_scenario
from mavformation.scenario.offline import run_scenario

SCENARIOS = Path(__file__).resolve().parent.parent / "tools" / "scenarios"


def _one_by_one(self: batch_step.SwarmStep) -> list[object]:
    reports = [loop.act() for loop in self.loops]
    assert all(r is not None for r in reports)
    return reports


@pytest.mark.parametrize(("name", "duration_s"), [("grid_10", 2.0), ("paper_fig9b_halfspace", 9.0)])
def test_swarm_step_writes_the_bytes_of_agents_one_by_one(
    name: str, duration_s: float, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    sc = load_scenario(SCENARIOS / f"{name}.toml")
    sc = dataclasses.replace(
        sc, duration_s=duration_s, settle_time_s=min(sc.settle_time_s, duration_s / 2)
    )
    run_scenario(sc, tmp_path / "batched", record_timing=False, plots=False)
    monkeypatch.setattr(batch_step.SwarmStep, "act", _one_by_one)
    run_scenario(sc, tmp_path / "alone", record_timing=False, plots=False)
    batched = (tmp_path / "batched" / "telemetry.csv").read_bytes()
    alone = (tmp_path / "alone" / "telemetry.csv").read_bytes()
    assert batched.count(b"\n") == alone.count(b"\n") > 10 * int(duration_s)
    assert batched == alone
