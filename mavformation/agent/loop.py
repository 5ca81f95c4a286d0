"""``AgentLoop``: the agent (agent/control.py) on its ports, a VehicleLink and a NeighbourBus."""

from __future__ import annotations

from typing import TYPE_CHECKING

from mavformation.agent.ports import NeighbourBus, OwnState, VehicleLink
from mavformation.agent.step_types import PendingStep, StepReport
from mavformation.core.mpc import MpcStep

if TYPE_CHECKING:
    from mavformation.agent.control import FormationAgent


class AgentLoop:
    """The agent on its ports: ``sense`` reads and shares the own state, ``act`` solves and sends.

    Split in two so that lockstep can wait for every neighbour's state of the same step between
    them (see docs/lockstep.md).
    """

    def __init__(self, agent: FormationAgent, link: VehicleLink, bus: NeighbourBus) -> None:
        self.agent = agent
        self.link = link
        self.bus = bus
        self._own: OwnState | None = None

    def sense(self) -> OwnState | None:
        own = self.link.latest_state()
        if own is not None:
            self._own = own
            self.bus.publish(self.agent.published(own))
        return own

    def act(self) -> StepReport | None:
        pending = self.begin_act()
        if pending is None:
            return None
        return self.end_act(pending, self.agent.mpc.solve(*pending.qp_args()))

    def begin_act(self) -> PendingStep | None:
        """``act`` up to the QP (None without a new own state); ``end_act`` completes it."""
        own, self._own = self._own, None
        if own is None:
            return None
        return self.agent.begin(own, self.bus.neighbours())

    def end_act(self, pending: PendingStep, res: MpcStep) -> StepReport:
        """``act`` from the QP's solution ``res``: the setpoint sent, the step's report."""
        sp, report = self.agent.finish(pending, res)
        self.link.send_setpoint(sp)
        return report
