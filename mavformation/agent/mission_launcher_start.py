"""t = 0 from the launcher (MissionConfig.start_from_launcher; mavformation/launch/start.py).

Real time on sim-vehicles: the agent says its ready line (the launcher's readiness protocol) only
once it awaits t = 0 (vehicle reached, bus open, rule neighbours present, a ground start climbed,
within max_start_offset_m of its start), then waits in WAITING_START, the vehicle holding in its
own mode, until the launcher's ``StartGiven`` (the vehicles' clock of t = 0, all of them) or
``clock_wait_s``. From there on it is the ``--mission-start-s`` path: offboard START_LEAD_S before
t = 0, the first row at t = 0. Part of the mission (mission.py), pure: actions out, no I/O.
"""

from __future__ import annotations

import json
import logging
import math
from typing import Literal

from mavformation.agent.mission_protocol import (
    ALIVE_CHECK_S,
    EXIT_NEIGHBOURS,
    EXIT_VEHICLE,
    MissionConfig,
    Phase,
)
from mavformation.agent.ports import MissionLink
from mavformation.launch.readiness import ready_line

log = logging.getLogger("mavformation.agent")


class LauncherStart:
    """What MissionStart (its subclass) provides and these states use."""

    cfg: MissionConfig
    link: MissionLink
    phase: Phase
    start_s: float | None
    _deadline_s: float
    _last_state_s: float

    def _fail(self, line: str, code: int) -> None:
        raise NotImplementedError

    def _say(self, line: str, stream: Literal["out", "err"] = "out") -> None:
        raise NotImplementedError

    def _start_offset_m(self) -> float | None:
        raise NotImplementedError

    def _refuse_start(self, off_m: float) -> None:
        raise NotImplementedError

    def _wait_start(self, now_s: float) -> None:
        raise NotImplementedError

    def _await_launcher(self, now_s: float) -> None:
        """Ready for t = 0: refused if off its start, else say so and wait for the launcher."""
        c = self.cfg
        off = self._start_offset_m()
        if off is not None and off > c.max_start_offset_m:
            self._refuse_start(off)
            return
        self.phase = Phase.WAITING_START
        self._deadline_s = now_s + c.clock_wait_s
        self._last_state_s = now_s
        self._say(ready_line("agent", vehicle=c.vehicle_id))

    def _launcher_wait(self, now_s: float) -> None:
        """WAITING_START before the launcher's t = 0: bounded, and the vehicle still there."""
        vid = self.cfg.vehicle_id
        if now_s >= self._deadline_s:
            self._fail(f"agent {vid}: no t = 0 from the launcher after {self.cfg.clock_wait_s:g} "
                       "s (every agent must be ready first; see the launcher's output)",
                       EXIT_NEIGHBOURS)  # fmt: skip
        elif now_s - self._last_state_s >= ALIVE_CHECK_S:
            self._last_state_s = now_s
            if not self.link.vehicle_alive():
                self._fail(f"agent {vid}: vehicle lost (no heartbeat)", EXIT_VEHICLE)

    def _start_given(self, now_s: float, t0_s: float) -> None:
        """The launcher's t = 0 (the vehicles' clock): taken once, while awaited."""
        c = self.cfg
        if not c.start_from_launcher or self.start_s is not None or not math.isfinite(t0_s):
            log.warning("vehicle %d: t = 0 %r from the launcher ignored (not awaited)",
                        c.vehicle_id, t0_s)  # fmt: skip
            return
        self.start_s = t0_s
        clock = {"mission_start_s": t0_s, "from": "launcher"}
        self._say(json.dumps({"vehicle": c.vehicle_id, "clock": clock}))
        if self.phase is Phase.WAITING_START:
            self._wait_start(now_s)
