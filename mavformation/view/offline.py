"""The offline runner's observer (``run_scenario(observe=...)``): every step into a recording."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from mavformation.agent.control import StepReport
from mavformation.scenario.schema import Scenario
from mavformation.view.recorder import SwarmRecorder
from mavformation.view.samples import attitude_from_ned, from_report

RRD_NAME = "recording.rrd"  # beside telemetry.csv in a run directory


class OfflineView:
    """Collects each step's samples (attitude from the airframe) into a SwarmRecorder."""

    def __init__(self, rec: object, scenario: Scenario, *, flush_every: int = 1500) -> None:
        self.recorder = SwarmRecorder(rec, scenario, flush_every=flush_every)  # type: ignore[arg-type]
        self._mpc = scenario.controller
        self.recorder.log_static()

    def __call__(
        self, reports: dict[int, StepReport], q_ned_frd: dict[int, NDArray[np.float64]]
    ) -> None:
        self.recorder.add_step(
            [
                from_report(vid, r, self._mpc, attitude_from_ned(q_ned_frd[vid]))
                for vid, r in reports.items()
            ]  # fmt: skip
        )

    def close(self) -> None:
        self.recorder.close()
