"""An agent's live view: its steps streamed to a viewer from a background thread.

The control loop only reads the vehicle's attitude and the neighbours' positions it already
holds and puts one tuple on a bounded queue (``put_nowait``): when the recorder is behind, the
step is dropped and counted, never waited for. The thread turns the steps into samples and sends
them in batches every ``period_s`` (mavformation/view/recorder.py), so rerun's Python layer
holds the GIL for one batch at a time, not per step.
"""

from __future__ import annotations

import logging
import queue
import threading
from collections.abc import Callable, Mapping
from typing import Any

import numpy as np
from numpy.typing import NDArray

from mavformation.agent.control import StepReport
from mavformation.scenario.schema import Scenario

log = logging.getLogger("mavformation.view")
F64 = NDArray[np.float64]
_Item = tuple[StepReport, F64 | None, dict[int, F64]]


class LiveView:
    """One agent's steps -> a SwarmRecorder on a RecordingStream, off the control thread."""

    def __init__(
        self,
        scenario: Scenario,
        vehicle_id: int,
        make_stream: Callable[[], Any],
        *,
        attitude: Callable[[], F64 | None] = lambda: None,
        neighbours: Callable[[], Mapping[int, Any]] = dict,
        queue_size: int = 500,
        period_s: float = 0.2,
    ) -> None:
        self.scenario = scenario
        self.vehicle_id = vehicle_id
        self._make_stream = make_stream
        self._attitude = attitude
        self._neighbours = neighbours
        self._q: queue.Queue[_Item] = queue.Queue(queue_size)
        self._stop = threading.Event()
        self._period_s = period_s
        self.dropped = 0  # steps not recorded because the queue was full
        self.failed: str | None = None  # why the view stopped (the flight goes on)
        self._thread = threading.Thread(target=self._run, name=f"view-{vehicle_id}", daemon=True)
        self._thread.start()

    def __call__(self, report: StepReport) -> None:
        """The control thread's part: O(neighbours), never blocks."""
        if self.failed is not None:
            return
        try:
            q = self._attitude()
            others = {j: nb.pos_enu_m for j, nb in self._neighbours().items()}
            self._q.put_nowait((report, q, others))
        except queue.Full:
            self.dropped += 1
        except Exception as exc:  # the view never stops the flight
            self.failed = f"{type(exc).__name__}: {exc}"

    def close(self, timeout_s: float = 5.0) -> None:
        """Send what is queued and stop (bounded: a viewer gone away does not hold us)."""
        self._stop.set()
        self._thread.join(timeout_s)

    def _run(self) -> None:
        try:
            from mavformation.view.recorder import SwarmRecorder
            from mavformation.view.samples import from_report

            rec = self._make_stream()
            recorder = SwarmRecorder(rec, self.scenario, flush_every=10**9)
            recorder.log_static()  # every agent the same static data: idempotent
            mpc = self.scenario.controller
            stopping = False
            while not stopping:
                stopping = self._stop.wait(self._period_s)  # a batch per period, or the end
                while True:
                    try:
                        r, q, others = self._q.get_nowait()
                    except queue.Empty:
                        break
                    recorder.add(from_report(self.vehicle_id, r, mpc, q), others)
                recorder.flush()
            try:
                recorder.close(timeout_s=5.0)
            except RuntimeError as exc:  # the viewer went away: the file sink has it all
                log.warning("agent %d: view: %s", self.vehicle_id, exc)
        except Exception as exc:
            self.failed = f"{type(exc).__name__}: {exc}"
            log.warning("agent %d: view stopped (%s); the flight goes on", self.vehicle_id, exc)


def agent_view(opts: Any, mission: Any) -> LiveView:
    """The live view of one agent (``AgentOptions`` with ``view_url``) flying ``mission``."""
    from mavformation.view.viewer import open_stream

    link = mission.link
    attitude = getattr(link, "attitude_q_enu_flu", None)

    def neighbours() -> Mapping[int, Any]:
        bus = mission.bus
        return {} if bus is None else bus.neighbours()

    rrd = None if opts.out_dir is None else opts.out_dir / f"agent_{opts.vehicle_id}.rrd"
    return LiveView(
        opts.scenario,
        opts.vehicle_id,
        lambda: open_stream(opts.view_recording_id, rrd, opts.view_url),
        attitude=attitude if attitude is not None else (lambda: None),
        neighbours=neighbours,
    )
