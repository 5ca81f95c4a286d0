"""Payload v3 over real Zenoh peers on 127.0.0.1: a state with a shared plan arrives with its
plan, a state without one (v2) arrives as before (docs/zenoh.md, "Payload v3")."""

from __future__ import annotations

import socket

import numpy as np

from mavformation.adapters.zenoh.bus import ZenohNeighbourBus
from mavformation.adapters.zenoh.config import mesh_peer_configs
from mavformation.agent.ports import NeighbourState, SimClock

POS = np.array([1.0, 2.0, 3.0])
PLAN = POS + np.outer(np.arange(1, 10) * 0.16, [0.5, -0.25, 0.0])


def _ports(n: int) -> list[int]:
    out = []
    for _ in range(n):
        with socket.socket() as s:
            s.bind(("127.0.0.1", 0))
            out.append(s.getsockname()[1])
    return out


def test_a_shared_plan_crosses_the_bus_and_a_state_without_one_still_does() -> None:
    cfgs = mesh_peer_configs([f"tcp/127.0.0.1:{p}" for p in _ports(2)])
    a = ZenohNeighbourBus(1, "plans", cfgs[0], SimClock())
    b = ZenohNeighbourBus(2, "plans", cfgs[1], SimClock())
    try:
        assert a.wait_present([2], 10.0) and b.wait_present([1], 10.0)
        a.publish(NeighbourState(1, 0.02, POS, np.zeros(3), 1, 1, False, PLAN, 0.16))
        assert b.wait_for_step(1, [1], 10.0)
        got = b.neighbours()[1]
        assert got.plan_enu_m is not None and np.abs(got.plan_enu_m - PLAN).max() < 1e-6
        assert got.leg_index == 1 and abs(got.plan_dt_s - 0.16) < 1e-7
        a.publish(NeighbourState(1, 0.04, POS, np.zeros(3), 2, 1, False))
        assert b.wait_for_step(2, [1], 10.0)
        assert b.neighbours()[1].plan_enu_m is None and b.neighbours()[1].seq == 2
    finally:
        a.close()
        b.close()
