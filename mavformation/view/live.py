"""An agent's live view: its steps handed to a writer process that streams them to a viewer.

On each step the control loop reads the vehicle's attitude and the neighbours' positions it
already holds and copies them with the step's report into shared memory
(mavformation/view/handoff.py): no rerun call, no lock shared with the writer. When the writer
is behind, the step is dropped and counted (``dropped``), never waited for.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from mavformation.agent.control import StepReport
from mavformation.scenario.schema import Scenario
from mavformation.view.handoff import ViewFeed

F64 = NDArray[np.float64]


class LiveView:
    """One agent's steps -> a writer process's recorder (file and/or viewer), off the loop."""

    def __init__(
        self,
        scenario: Scenario,
        vehicle_id: int,
        *,
        rrd_path: Path | None,
        connect_url: str | None = None,
        recording_id: str = "mavformation",
        attitude: Callable[[], F64 | None] = lambda: None,
        neighbours: Callable[[], Mapping[int, Any]] = dict,
        slots: int = 500,
        period_s: float = 0.2,
    ) -> None:
        self.vehicle_id = vehicle_id
        self._attitude = attitude
        self._neighbours = neighbours
        self.feed = ViewFeed(
            scenario, rrd_path=rrd_path, connect_url=connect_url, recording_id=recording_id,
            per_agent=True, slots=slots, period_s=period_s, flush_every=10**9,
        )  # fmt: skip
        self._failed: str | None = None

    @property
    def dropped(self) -> int:
        return self.feed.dropped

    @property
    def failed(self) -> str | None:
        return self._failed or self.feed.failed

    def __call__(self, report: StepReport) -> None:
        """The control thread's part: copies, one pipe write, never a wait."""
        if self.failed is not None:
            return
        try:
            others = {j: nb.pos_enu_m for j, nb in self._neighbours().items()}
            self.feed.put(self.vehicle_id, report, self._attitude(), others)
        except Exception as exc:  # the view never stops the flight
            self._failed = f"{type(exc).__name__}: {exc}"

    def close(self, timeout_s: float = 20.0) -> None:
        """Let the writer send what it has (bounded: a viewer gone away does not hold us)."""
        self.feed.close(timeout_s)


def agent_view(opts: Any, mission: Any) -> LiveView:
    """The live view of one agent (``AgentOptions`` with ``view_url``) flying ``mission``."""
    link = mission.link
    attitude = getattr(link, "attitude_q_enu_flu", None)

    def neighbours() -> Mapping[int, Any]:
        bus = mission.bus
        return {} if bus is None else bus.neighbours()

    rrd = None if opts.out_dir is None else opts.out_dir / f"agent_{opts.vehicle_id}.rrd"
    return LiveView(
        opts.scenario,
        opts.vehicle_id,
        rrd_path=rrd,
        connect_url=opts.view_url,
        recording_id=opts.view_recording_id,
        attitude=attitude if attitude is not None else (lambda: None),
        neighbours=neighbours,
    )
