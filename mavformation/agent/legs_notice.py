"""The GCS sees the current formation leg: on every leg change the agent sends its vehicle a
STATUSTEXT ``"leg 2/4: column"`` (MAV_SEVERITY_NOTICE), which the vehicle shows its GCS
(sim_vehicles relays it as its own; QGroundControl lists it in its messages, MAVProxy prints it),
and writes the same on its status stream. docs/mavlink.md, "Formation legs".
"""

from __future__ import annotations

from collections.abc import Callable

from mavformation.agent.control import FormationAgent
from mavformation.agent.mission_protocol import Record
from mavformation.agent.ports import MissionLink
from mavformation.core.leg_reference import LegReference


def leg_text(agent: FormationAgent, index: int) -> str:
    """``"leg k/n: name"`` (1-based, as a GCS counts mission items), at most 50 characters."""
    assert isinstance(agent.structure, LegReference)
    legs = agent.structure.legs
    return f"leg {index + 1}/{len(legs)}: {legs[index].name}"[:50]


def announce_leg(
    agent: FormationAgent, shown: int, rec: Record, link: MissionLink, say: Callable[[str], None]
) -> int:
    """Tell the vehicle (and the status stream) when the leg after the recorded step is no
    longer ``shown``; returns the leg now shown. No-op for a scenario without legs. (The leg is
    the step's own, carried by its Record: a poll may take two lockstep steps before its
    actions are done.)"""
    index = rec.leg_index
    if index != shown:
        text = leg_text(agent, index)
        link.notify(text)
        say(f"agent {agent.cfg.vehicle_id}: {text} at t = {rec.report.t_s:.2f} s")
    return index
