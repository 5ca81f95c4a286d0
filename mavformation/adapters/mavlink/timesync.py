"""The vehicle's boot clock against Unix time, by MAVLink TIMESYNC (docs/mission_clock.md)."""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable
from typing import Any

from pymavlink.dialects.v20 import common as mavlink

from mavformation.adapters.mavlink.session import LinkError, Session
from mavformation.agent.mission_clock import ClockSync, offset_from_probes

log = logging.getLogger(__name__)


def probe_clock(
    send: Callable[[Any], bool],
    session: Session,
    cond: threading.Condition,
    answers: dict[int, tuple[int, float]],
    stop: threading.Event,
    sysid: int,
    timeout_s: float = 2.0,
    probes: int = 40,
) -> ClockSync:
    """``probes`` TIMESYNC requests 10 ms apart (over many control steps, so that some meet the
    vehicle's clock just after a tick and some a quiet moment of a loaded machine), answered
    within ``timeout_s`` into ``answers`` (our ts1 [ns] -> (tc1 [ns], receipt Unix s), filled by
    the receive thread under ``cond``); mission_clock.offset_from_probes."""
    with cond:
        answers.clear()
    sent: list[int] = []
    for _ in range(probes):
        ts1 = time.time_ns()
        sent.append(ts1)
        send(mavlink.MAVLink_timesync_message(0, ts1))
        stop.wait(0.01)
    session.wait(lambda: len(answers) >= len(sent), timeout_s)
    with cond:
        got = [(t / 1e9, answers[t][0] / 1e9, answers[t][1]) for t in sent if t in answers]
    if not got:
        raise LinkError(
            f"vehicle {sysid}: no TIMESYNC answer within {timeout_s:g} s: its clock "
            "cannot be mapped to the agreed t = 0 (give --mission-start-s instead)"
        )
    sync = offset_from_probes(got)
    log.info(
        "vehicle %d: clock offset %.6f s +- %.6f s (%d probes, best rtt %.3f ms)",
        sysid, sync.offset_s, sync.uncertainty_s, sync.probes, sync.rtt_s * 1e3,
    )  # fmt: skip
    return sync
