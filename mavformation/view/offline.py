"""The offline runner's observer (``run_scenario(observe=...)``): every step into a recording.

The control loop copies each step into shared memory (mavformation/view/handoff.py); a writer
process makes the recording. An offline run is not real time, so when the writer is behind the
run waits for it (``waits``) rather than leave steps out of the file.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from mavformation.agent.control import StepReport
from mavformation.scenario.schema import Scenario
from mavformation.view.handoff import ViewFeed

RRD_NAME = "recording.rrd"  # beside telemetry.csv in a run directory


class OfflineView:
    """Every vehicle's step (attitude from its airframe) -> the writer process's recorder."""

    def __init__(
        self,
        scenario: Scenario,
        rrd_path: Path | None,
        *,
        connect_url: str | None = None,
        recording_id: str = "mavformation",
        slots: int | None = None,
    ) -> None:
        live = connect_url is not None  # a viewer sees the run as it flies: send often
        self.feed = ViewFeed(
            scenario, rrd_path=rrd_path, connect_url=connect_url, recording_id=recording_id,
            wait_when_full=True, slots=slots, period_s=0.2 if live else 5.0,
            flush_every=100 if live else 1500,
        )  # fmt: skip

    def __call__(
        self, reports: dict[int, StepReport], q_ned_frd: dict[int, NDArray[np.float64]]
    ) -> None:
        self.feed.put_step(reports, q_ned_frd)

    @property
    def failed(self) -> str | None:
        """Why the recording is not complete (said on stderr when it happened), or None."""
        return self.feed.failed

    def end_input(self) -> None:
        """The run has flown its last step: the writer finishes while the run goes on."""
        self.feed.end_input()

    def close(self, timeout_s: float = 120.0) -> None:
        """Wait (bounded) for the writer to finish the recording."""
        self.feed.close(timeout_s)
