"""Shared plans (``neighbour_prediction = "shared_plan"``): payload v3 beside v1/v2, and the
half-space rows against a neighbour's shared plan (docs/zenoh.md, docs/mpc.md)."""

from __future__ import annotations

import struct
from pathlib import Path

import numpy as np
import pytest

from mavformation.adapters.zenoh import wire
from mavformation.adapters.zenoh.wire import PayloadError, PayloadReason, decode_state, encode_state
from mavformation.agent.control import FormationAgent
from mavformation.agent.ports import NeighbourState, OwnState
from mavformation.core.formation import VirtualStructure
from mavformation.core.leg_reference import agent_reference
from mavformation.core.params import MpcConfig
from mavformation.core.separation import PLAN_STRIDE_STEPS, SeparationPlanner, plan_positions
from mavformation.scenario.load import loads_scenario
from mavformation.scenario.offline import agent_config

REPO = Path(__file__).resolve().parents[2]
POS = np.array([10.0, -4.0, 3.0])
VEL = np.array([0.5, 0.25, 0.0])
DT_S = PLAN_STRIDE_STEPS * 0.02


def _state(plan: np.ndarray | None, leg: int = 0, settled: bool = False) -> NeighbourState:
    return NeighbourState(
        7, 3.5, POS, VEL, 99, leg, settled, plan, DT_S if plan is not None else 0.0
    )


def _line(points: int = 9) -> np.ndarray:
    return POS + VEL * (np.arange(1, points + 1) * DT_S)[:, None]


def test_v3_round_trip_carries_the_plan_within_float32() -> None:
    plan = _line()
    buf = encode_state(_state(plan, leg=2, settled=True))
    assert buf[2] == wire.VERSION == 3
    assert len(buf) == wire.payload_size(3, 9) == wire.PAYLOAD_V3_HEAD_SIZE + 12 * 9 == 182
    back = decode_state(buf)
    assert back.plan_enu_m is not None and back.plan_enu_m.shape == (9, 3)
    assert np.abs(back.plan_enu_m - plan).max() < 1e-6  # float32 offsets of < 1 m
    assert back.plan_dt_s == pytest.approx(DT_S, rel=1e-7)
    assert (back.leg_index, back.leg_settled, back.seq, back.vehicle_id) == (2, True, 99, 7)
    assert back.pos_enu_m.tolist() == POS.tolist()


def test_old_payloads_still_decode_and_a_state_without_a_plan_is_sent_as_before() -> None:
    """v1 and v2 as an older build writes them (the documented layouts, packed here)."""
    head = (b"MF", 1, 0, 7, 99, 3.5, *POS, *VEL)
    v1 = struct.pack("<2sBBHId3d3d", *head)
    v2 = struct.pack("<2sBBHId3d3dHB", b"MF", 2, *head[2:], 4, 1)
    for buf, leg in ((v1, (0, False)), (v2, (4, True))):
        s = decode_state(buf)
        assert s.plan_enu_m is None and (s.leg_index, s.leg_settled) == leg
        assert s.pos_enu_m.tolist() == POS.tolist() and s.vel_enu_m_s.tolist() == VEL.tolist()
    assert encode_state(_state(None)) == v1
    assert encode_state(_state(None, 4, True)) == v2


@pytest.mark.parametrize(
    ("edit", "reason"),
    [
        (lambda b: b[:69] + bytes([0]) + b[70:74], PayloadReason.PLAN),  # 0 points
        (lambda b: b[:69] + bytes([33]) + b[70:], PayloadReason.PLAN),  # over the maximum
        (lambda b: b[:-1], PayloadReason.SHORT),
        (lambda b: b + b"\x00", PayloadReason.LONG),
        (lambda b: b[:70] + struct.pack("<f", 0.0) + b[74:], PayloadReason.PLAN),
        (lambda b: b[:74] + struct.pack("<f", float("nan")) + b[78:], PayloadReason.NON_FINITE),
        (lambda b: b[:74] + struct.pack("<f", 2e4) + b[78:], PayloadReason.PLAN),
        (lambda b: b[:60], PayloadReason.SHORT),
    ],
)
def test_bad_v3_payloads_are_refused_with_their_reason(edit, reason: PayloadReason) -> None:  # type: ignore[no-untyped-def]
    buf = encode_state(_state(_line()))
    with pytest.raises(PayloadError) as exc:
        decode_state(edit(buf))
    assert exc.value.reason is reason


def test_the_encoder_refuses_a_plan_it_cannot_carry() -> None:
    for plan in (np.zeros((0, 3)), np.zeros((33, 3)), np.zeros((4, 2)), POS + np.full((3, 3), 2e4)):
        with pytest.raises(ValueError):
            encode_state(_state(plan))


def _planner(share: bool) -> SeparationPlanner:
    return SeparationPlanner((7,), 80, 0.02, 20, 2.0, 1.0, 0.05, 0.1, 0.0, share)


def test_rows_follow_the_shared_plan() -> None:
    """A plan along a straight line at VEL gives the rows that VEL itself gives (extrapolated to
    the plan's end, where the plan is held); without sharing the plan is ignored."""
    own = np.array([10.0, -2.0, 3.0])
    args = (0.0, own, own, (7,), POS[None, :])
    rest = (np.array([0.1]), np.array([[1.0, 1.0, 0.0]]))
    plan_rows = _planner(True).rows(*args, np.zeros((1, 3)), *rest, 1.0, [(DT_S, _line())])
    cv_rows = _planner(True).rows(*args, VEL[None, :], *rest, 9 * DT_S)
    assert plan_rows.rhs_m == pytest.approx(cv_rows.rhs_m, abs=1e-12)
    assert plan_rows.normal_enu == pytest.approx(cv_rows.normal_enu, abs=1e-12)
    ignored = _planner(False).rows(*args, np.zeros((1, 3)), *rest, 1.0, [(DT_S, _line())])
    held = _planner(False).rows(*args, np.zeros((1, 3)), *rest, 1.0)
    assert ignored.rhs_m == pytest.approx(held.rhs_m, abs=0.0)


def test_plan_positions_interpolate_from_the_state() -> None:
    t = np.array([0.0, DT_S / 2, DT_S, 20.0])
    p = plan_positions(POS, DT_S, _line(), t)
    assert p == pytest.approx(np.stack([POS, POS + VEL * DT_S / 2, POS + VEL * DT_S, _line()[-1]]))


def test_an_agent_shares_every_8th_point_of_its_last_plan() -> None:
    """One step of a half-space scenario with "shared_plan": the state it publishes carries its
    plan (every 8th predicted position, 9 points at N = 80) as payload v3."""
    path = REPO / "tools/scenarios/halfspace_wedge.toml"
    sc = loads_scenario(
        path.read_text(), str(path), ("controller.neighbour_prediction=shared_plan",)
    )
    v = next(u for u in sc.vehicles if u.collision)  # the vehicle that avoids the others
    agent = FormationAgent(
        agent_config(sc, v),
        agent_reference(sc.formation, sc.legs, v.vehicle_id, VirtualStructure(sc.formation)),
    )
    own = OwnState(0.0, np.asarray(v.start_enu_m, dtype=float), np.zeros(3), 0)
    assert agent.published(own).plan_enu_m is None  # no plan before the first solve
    others = {
        u.vehicle_id: NeighbourState(
            u.vehicle_id, 0.0, np.asarray(u.start_enu_m, dtype=float), np.zeros(3), 0
        )
        for u in sc.vehicles[1:]
    }
    _, report = agent.step(own, others)
    sent = agent.published(OwnState(0.02, own.pos_enu_m, np.zeros(3), 1))
    assert sent.plan_enu_m is not None and sent.plan_enu_m.shape == (9, 3)
    assert sent.plan_dt_s == pytest.approx(DT_S)
    back = decode_state(encode_state(sent))
    assert back.plan_enu_m is not None and np.abs(back.plan_enu_m - sent.plan_enu_m).max() < 1e-5


def test_shared_plan_needs_the_halfspace_rule() -> None:
    with pytest.raises(ValueError, match="neighbour_prediction"):
        MpcConfig(neighbour_prediction="shared_plan")
