"""The leg logic (core/legs.py, core/leg_reference.py): schedules, the slot ramp, agreement."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pytest

from mavformation.core.leg_reference import LegReference, LegStatus
from mavformation.core.legs import Leg, LegTrajectory, check_legs, smoothstep
from mavformation.core.params import FormationSlot, StructureTrajectory

TS = 0.02
TRAJ = StructureTrajectory(origin_enu_m=(0.0, 0.0, 2.0), speed_m_s=0.5)


def slots(*offsets: tuple[float, float]) -> tuple[FormationSlot, ...]:
    return tuple(FormationSlot(i + 1, (x, y, 0.0)) for i, (x, y) in enumerate(offsets))


ABREAST = slots((0.0, 0.0), (0.0, 1.5))
SWAPPED = slots((0.0, 0.0), (0.0, -1.5))
COLUMN = slots((0.0, 0.0), (-1.5, 0.0))


def timed_legs(ramp_s: float = 4.0) -> tuple[Leg, ...]:
    return (
        Leg("abreast", ABREAST),
        Leg("column", COLUMN, start_s=5.0, ramp_s=ramp_s),
        Leg("swapped", SWAPPED, start_s=12.0, ramp_s=ramp_s),
    )


def settled_legs(tol_m: float = 0.1, hold_s: float = 1.0) -> tuple[Leg, ...]:
    return (
        Leg("abreast", ABREAST, ramp_s=1.0),
        Leg("swapped", SWAPPED, "when_settled", None, tol_m, hold_s, ramp_s=2.0),
    )


@dataclass(frozen=True)
class Peer:
    leg_index: int
    leg_settled: bool


def test_smoothstep_ends_and_slope() -> None:
    assert smoothstep(-1.0) == 0.0 and smoothstep(0.0) == 0.0
    assert smoothstep(1.0) == 1.0 and smoothstep(2.0) == 1.0
    assert smoothstep(0.5) == pytest.approx(0.5)
    h = 1e-6  # zero slope at both ends: the ramp starts and ends without a velocity step
    assert (smoothstep(h) - smoothstep(0.0)) / h < 1e-5
    assert (smoothstep(1.0) - smoothstep(1.0 - h)) / h < 1e-5


def test_timed_legs_switch_at_their_times_and_end_on_the_new_slots() -> None:
    ref = LegReference(TRAJ, timed_legs(), 2)
    straight = np.array([0.5, 0.0, 0.0])
    cases = ((4.99, (0.0, 1.5)), (9.0, (-1.5, 0.0)), (16.0, (0.0, -1.5)), (30.0, (0.0, -1.5)))
    for t, offset in cases:
        r = ref.reference_enu_m(2, np.array([t]))[0]
        expect = np.array([0.0, 0.0, 2.0]) + straight * t + [offset[0], offset[1], 0.0]
        np.testing.assert_allclose(r, expect, atol=1e-12)


def test_the_reference_never_steps() -> None:
    """Across both ramps: per-step change at most the structure's 0.5 m/s plus the ramp's
    peak 1.5 |Delta rho| / ramp_s (core/legs.py), times Ts, plus rounding."""
    ramp_s = 4.0
    ref = LegReference(TRAJ, timed_legs(ramp_s), 2)
    t = np.arange(0.0, 20.0, TS)
    r = ref.reference_enu_m(2, t)
    step = np.linalg.norm(np.diff(r, axis=0), axis=1)
    delta = max(np.hypot(1.5, 1.5), 3.0)  # abreast -> column, column -> swapped (at most 3 m)
    assert step.max() <= (0.5 + 1.5 * delta / ramp_s) * TS + 1e-9
    # and the velocity is continuous too: no step in the second difference beyond the ramp's
    # acceleration 6 |Delta rho| / ramp_s^2 (at its ends) times Ts^2
    acc = np.linalg.norm(np.diff(r, 2, axis=0), axis=1)
    assert acc.max() <= 6 * delta / ramp_s**2 * TS**2 * 1.01


def test_the_preview_sees_a_scheduled_change_ahead() -> None:
    ref = LegReference(TRAJ, timed_legs(), 1)
    horizon = 4.5 + TS * np.arange(1, 81)  # crosses the switch at 5 s
    batch = ref.reference_enu_m(2, horizon)
    one_by_one = np.vstack([ref.reference_enu_m(2, np.array([t])) for t in horizon])
    np.testing.assert_array_equal(batch, one_by_one)
    assert not np.allclose(batch[-1, :2] - [0.5 * horizon[-1], 0.0], [0.0, 1.5])  # ramping


def test_a_leg_trajectory_keeps_position_and_heading_continuous() -> None:
    turning = StructureTrajectory(origin_enu_m=(0.0, 0.0, 2.0), speed_m_s=0.5, yaw_rate_rad_s=0.1)
    legs = (
        Leg("a", ABREAST),
        Leg("hover", COLUMN, start_s=6.0, trajectory=LegTrajectory(speed_m_s=0.0)),
        Leg("climb", ABREAST, start_s=9.0, trajectory=LegTrajectory(climb_rate_m_s=0.2)),
    )
    ref = LegReference(turning, legs, 1)
    t = np.array([6.0 - 1e-9, 6.0, 9.0 - 1e-9, 9.0])
    pos, psi = ref.pose(t)
    np.testing.assert_allclose(pos[0], pos[1], atol=1e-8)
    np.testing.assert_allclose(pos[2], pos[3], atol=1e-8)
    np.testing.assert_allclose(psi[:2], [0.6, 0.6], atol=1e-8)
    # hovering (speed 0) but still turning at the inherited yaw rate, then climbing
    p8, psi8 = ref.pose(np.array([8.0]))
    np.testing.assert_allclose(p8[0], pos[1], atol=1e-12)
    assert psi8[0] == pytest.approx(0.8)
    p10, _ = ref.pose(np.array([10.0]))
    assert p10[0, 2] == pytest.approx(pos[3, 2] + 0.2)


def fly_to_slot(ref: LegReference, vid: int, t_s: float, peers: dict[int, Peer]) -> None:
    ref.observe(t_s, ref.slot_enu_m(vid, t_s), peers)


def test_settled_flag_needs_the_hold_time_after_the_ramp() -> None:
    ref = LegReference(TRAJ, settled_legs(hold_s=1.0), 1)
    peers = {2: Peer(0, False)}
    for k in range(int(1.0 / TS)):  # during leg 0's ramp: not counted
        fly_to_slot(ref, 1, k * TS, peers)
    assert not ref.status().settled
    k0 = int(1.0 / TS)
    for k in range(k0, k0 + int(1.0 / TS)):
        fly_to_slot(ref, 1, k * TS, peers)
    assert not ref.status().settled
    fly_to_slot(ref, 1, (k0 + 50) * TS, peers)
    assert ref.status().settled and ref.status().index == 0


def test_leaving_the_tolerance_restarts_the_hold() -> None:
    ref = LegReference(TRAJ, settled_legs(tol_m=0.1, hold_s=0.5), 1)
    peers = {2: Peer(0, False)}
    t = 1.0
    for _ in range(20):  # 0.38 s in the tolerance
        fly_to_slot(ref, 1, t, peers)
        t += TS
    ref.observe(t, ref.slot_enu_m(1, t) + [0.2, 0.0, 0.0], peers)  # out
    t += TS
    for _ in range(20):
        fly_to_slot(ref, 1, t, peers)
        t += TS
    assert not ref.status().settled
    for _ in range(6):
        fly_to_slot(ref, 1, t, peers)
        t += TS
    assert ref.status().settled
    ref.observe(t, ref.slot_enu_m(1, t) + [2.0, 0.0, 0.0], peers)  # latched once settled
    assert ref.status().settled


def test_a_settled_leg_waits_for_every_vehicle() -> None:
    ref = LegReference(TRAJ, settled_legs(hold_s=0.0), 1)
    fly_to_slot(ref, 1, 1.0, {2: Peer(0, False)})
    assert ref.status() == LegStatus(0, True)
    for peers in ({}, {2: Peer(0, False)}):  # never heard from, or not settled
        for k in range(50):
            fly_to_slot(ref, 1, 1.0 + k * TS, peers)
        assert ref.status().index == 0
    fly_to_slot(ref, 1, 3.0, {2: Peer(0, True)})
    assert ref.status().index == 1 and not ref.status().settled
    assert ref.history == [(0, 0.0), (1, 3.0)]
    # the new leg starts from the old slots at its start and ramps from there
    r = ref.reference_enu_m(2, np.array([3.0, 5.0]))
    np.testing.assert_allclose(r[0], [1.5, 1.5, 2.0], atol=1e-12)
    np.testing.assert_allclose(r[1], [2.5, -1.5, 2.0], atol=1e-12)


def test_an_agent_follows_a_vehicle_already_in_the_next_leg() -> None:
    ref = LegReference(TRAJ, settled_legs(), 1)
    ref.observe(0.5, np.array([9.0, 9.0, 9.0]), {2: Peer(1, False)})  # far from its slot
    assert ref.status().index == 1


def test_every_agent_switches_at_the_same_step_on_a_shared_medium() -> None:
    """Agents decide on the statuses published at the start of the step (their own included)."""
    legs = settled_legs(hold_s=0.2)
    refs = {v: LegReference(TRAJ, legs, v) for v in (1, 2)}
    for k in range(200):
        t = k * TS
        medium = {v: Peer(r.status().index, r.status().settled) for v, r in refs.items()}
        # vehicle 2 reaches its slot 0.3 s after vehicle 1
        for v, r in refs.items():
            pos = r.slot_enu_m(v, t) + ([0.0, 0.0, 0.0] if v == 1 or t >= 1.3 else [0.5, 0, 0])
            r.observe(t, pos, {u: p for u, p in medium.items() if u != v})
    assert refs[1].history == refs[2].history
    assert refs[1].history[1][0] == 1 and refs[1].history[1][1] > 1.5


def test_check_legs_rules() -> None:
    ids = (1, 2)
    with pytest.raises(ValueError, match=r"legs\[1\]\.slots: every vehicle needs a slot .* 2"):
        check_legs((Leg("a", ABREAST), Leg("b", ABREAST[:1], start_s=3.0)), ids, 20.0)
    with pytest.raises(ValueError, match=r"legs\[2\]\.start_s: leg start times must increase"):
        legs = (Leg("a", ABREAST), Leg("b", COLUMN, start_s=5.0), Leg("c", ABREAST, start_s=5.0))
        check_legs(legs, ids, 20.0)
    with pytest.raises(ValueError, match=r"legs\[2\]\.start: an \"at_time\" leg cannot follow"):
        check_legs(settled_legs() + (Leg("c", ABREAST, start_s=9.0),), ids, 20.0)
    with pytest.raises(ValueError, match=r"legs\[0\]\.start: the first leg starts at t = 0"):
        check_legs((Leg("a", ABREAST, start_s=1.0),), ids, 20.0)
    with pytest.raises(ValueError, match=r"legs\[1\]\.start_s: required"):
        check_legs((Leg("a", ABREAST), Leg("b", COLUMN)), ids, 20.0)
    with pytest.raises(ValueError, match=r"legs\[1\]\.start_s: must be < duration_s"):
        check_legs((Leg("a", ABREAST), Leg("b", COLUMN, start_s=20.0)), ids, 20.0)
    with pytest.raises(ValueError, match=r"legs\[0\]\.slots\[1\]\.vehicle_id: names unknown"):
        check_legs((Leg("a", slots((0, 0), (0, 1), (0, 2))[::2]),), (1,), 20.0)


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"name": " "}, "name: must not be empty"),
        ({"ramp_s": 0.0}, "ramp_s: must be finite and > 0"),
        ({"settle_hold_s": 1.0}, 'settle_hold_s: only allowed with start = "when_settled"'),
        ({"start": "when_settled", "settle_hold_s": 1.0}, "settle_tolerance_m: required"),
        (
            {"start": "when_settled", "settle_tolerance_m": 0.0, "settle_hold_s": 1.0},
            "settle_tolerance_m: must be finite and > 0",
        ),  # fmt: skip
        ({"start": "when_settled", "start_s": 3.0}, "start_s: not allowed"),
        ({"slots": ABREAST + ABREAST[:1]}, r"slots\[2\]\.vehicle_id: duplicate slot"),
    ],
)
def test_leg_field_rules(kwargs: dict[str, object], match: str) -> None:
    args: dict[str, object] = {"name": "a", "slots": ABREAST} | kwargs
    with pytest.raises(ValueError, match=match):
        Leg(**args)  # type: ignore[arg-type]
