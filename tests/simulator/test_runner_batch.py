"""The real-time loop steps a large swarm's airframes together (fleet.step_many), bitwise as
each vehicle's own advance: the same states, step counts and telemetry after the same ticks."""

from __future__ import annotations

import dataclasses
import time

import numpy as np
import pytest

from sim_vehicles import cli
from sim_vehicles.physics.airframe import Airframe
from sim_vehicles.physics.fleet import MIN_BATCH
from sim_vehicles.runner import Runner
from sim_vehicles.vehicle import SimVehicle

TICKS = 5


def _fleet(base: int) -> list[SimVehicle]:
    a = cli.build_parser().parse_args([
        "--count", str(MIN_BATCH), "--in-air", "--api-port-base", str(base),
        "--api-local-base", str(base + 100), "--gcs-port", str(base + 200),
        "--gcs-local-base", str(base + 300),
    ])  # fmt: skip
    return [SimVehicle(c, time.monotonic()) for c in cli.build_configs(a)]


def test_batched_ticks_equal_one_by_one(monkeypatch: pytest.MonkeyPatch) -> None:
    alone, batched = _fleet(31000), _fleet(32000)
    runner = Runner(batched, lockstep=False, step_s=0.02)
    groups: list[int] = []
    step_group = Airframe.step_group

    def counted(group: list[Airframe], *args: object) -> None:
        groups.append(len(group))
        step_group(group, *args)  # type: ignore[arg-type]

    try:
        for _ in range(TICKS):
            for v in alone:
                v.advance()
            monkeypatch.setattr(Airframe, "step_group", staticmethod(counted))
            runner.advance_all()
            monkeypatch.setattr(Airframe, "step_group", staticmethod(step_group))
        assert groups == [MIN_BATCH] * TICKS  # every tick stepped the swarm on arrays
        for x, y in zip(alone, batched, strict=True):
            assert x.k == y.k == TICKS
            for f in dataclasses.fields(x.airframe.state):
                a, b = getattr(x.airframe.state, f.name), getattr(y.airframe.state, f.name)
                assert np.array_equal(np.asarray(a), np.asarray(b)), (x.sysid, f.name)
            assert x.snapshot() == y.snapshot()
    finally:
        runner.close()
        for v in alone:
            v.close()
