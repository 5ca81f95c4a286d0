"""The agent's collision bounds of the hold prediction on floats (FormationAgent._hold_rows) are
bit for bit those of the array path (merged_bounds, dominant_axes, the stale margin), for late,
stale and missing neighbours, both axis rules and both zero-axis rules; a non-finite coordinate
falls back to the array path."""

from __future__ import annotations

import numpy as np
import pytest

from mavformation.agent.control import AgentConfig, FormationAgent
from mavformation.agent.ports import NeighbourState, OwnState
from mavformation.core.formation import VirtualStructure
from mavformation.core.params import CollisionRule, Formation, FormationSlot, MpcConfig

RULES = (
    CollisionRule(2, (0.0, 1.0, 0.0)),
    CollisionRule(3, (0.8, 0.8, 0.0)),
    CollisionRule(4, (0.5, 0.0, 0.3)),
    CollisionRule(5, (0.0, 0.0, 0.0)),
    CollisionRule(6, (1.0, 1.0, 1.0), active_from_s=0.5),
    CollisionRule(7, (0.2, 0.4, 0.6)),  # never heard: missing
)


def _agent(axes: str, zero_rule: str) -> FormationAgent:
    cfg = MpcConfig(collision_axes=axes, zero_axis_rule=zero_rule)  # type: ignore[arg-type]
    structure = VirtualStructure(Formation(slots=(FormationSlot(1, (0.0, 0.0, 0.0)),)))
    return FormationAgent(AgentConfig(1, cfg, RULES), structure)


def _bits(rows: tuple[object, ...]) -> tuple[object, ...]:
    lo, hi, *rest = rows
    return (np.asarray(lo).tobytes(), np.asarray(hi).tobytes(), *rest)


@pytest.mark.parametrize("axes", ["all", "dominant"])
@pytest.mark.parametrize("zero_rule", ["ignore", "order"])
def test_float_rows_are_the_array_rows(axes: str, zero_rule: str) -> None:
    agent = _agent(axes, zero_rule)
    rng = np.random.default_rng(3)
    for _ in range(300):
        t = float(rng.uniform(0.0, 2.0))
        own = OwnState(t, rng.normal(size=3), rng.normal(size=3), 0)
        nbs = {}
        for nid in (2, 3, 4, 5, 6):
            age = float(rng.choice([0.0, 0.0, 0.1, 0.7, 1.5]))  # on time, late, stale
            pos = own.pos_enu_m + rng.normal(scale=1.5, size=3)
            if rng.random() < 0.2:  # exactly level with the own vehicle on one axis
                pos[int(rng.integers(3))] = own.pos_enu_m[int(rng.integers(3))]
            nbs[nid] = NeighbourState(nid, t - age, pos, rng.normal(size=3), 0)
        if rng.random() < 0.2:
            del nbs[int(rng.integers(2, 7))]
        fast = agent._hold_rows(own, nbs)
        assert fast is not None
        agent._float_rows = False
        try:
            slow = agent._collision_rows(own, nbs)
        finally:
            agent._float_rows = True
        assert _bits(fast) == _bits(slow)


def test_a_non_finite_neighbour_takes_the_array_path() -> None:
    agent = _agent("all", "ignore")
    own = OwnState(1.0, np.zeros(3), np.zeros(3), 0)
    nbs = {2: NeighbourState(2, 1.0, np.array([0.0, np.nan, 0.0]), np.zeros(3), 0)}
    assert agent._hold_rows(own, nbs) is None
    lo, hi, ids, _, _ = agent._collision_rows(own, nbs)
    assert ids == (2,)
    assert np.isnan(hi[1])  # numpy's NaN propagation, as before
