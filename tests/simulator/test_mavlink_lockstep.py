"""Lockstep (docs/lockstep.md): no advance without an answer, exactly one step per answer,
a counted miss on timeout; in-process and as a real subprocess. Its timings (steps per second,
the re-send period, the delay to a miss) are benchmarks: tools/bench_lockstep.py."""

from __future__ import annotations

import time
from typing import Any

HOVERISH = 0.4  # thrust: the value is irrelevant to the protocol
MASK = 0b0000_0111


def _answer(c: Any, t_ms: int, thrust: float = HOVERISH) -> None:
    c.mav.set_attitude_target_send(t_ms, 1, 1, MASK, [1.0, 0.0, 0.0, 0.0], 0, 0, 0, thrust)


def _lpos_times(c: Any, window_s: float) -> list[int]:
    out = []
    t0 = time.monotonic()
    while time.monotonic() - t0 < window_s:
        m = c.recv("LOCAL_POSITION_NED", 0.05)
        if m is not None:
            out.append(m.time_boot_ms)
    return out


def test_lockstep_inprocess(ports: Any, mh: Any) -> None:
    cfg = mh.make_config(0, ports, lockstep=True, lockstep_timeout_s=0.3)
    with mh.run_inprocess([cfg]) as vehicles, mh.client(ports.api_port_base) as c:
        v = vehicles[0]
        # no agent yet: time does not move; step 0 is re-sent; params/heartbeat work
        times = _lpos_times(c, 0.55)
        assert set(times) == {0} and len(times) >= 2
        assert c.get_param(1, "SIM_LOCKSTEP").param_value != 0.0
        assert c.wait_heartbeat() is not None
        assert v.k == 0
        _answer(c, 999)  # wrong time: becomes the latest command but releases nothing
        mh.wait_until(lambda: v.autopilot.last_setpoint is not None, 2.0, "the setpoint taken")
        assert c.recv("LOCAL_POSITION_NED", 1.0, time_boot_ms=0) is not None  # still step 0
        assert v.k == 0
        # each answer releases exactly one step
        t_ms = 0
        for _ in range(10):
            _answer(c, t_ms)
            m = c.recv("LOCAL_POSITION_NED", 1.0, time_boot_ms=t_ms + 20)
            assert m is not None
            t_ms += 20
        assert v.k == 10
        times = _lpos_times(c, 0.15)  # shorter than the timeout: nothing moves
        assert set(times) <= {200} and v.k == 10
        # no answer: after the 0.3 s timeout the vehicle steps once on its last command
        m = c.recv("LOCAL_POSITION_NED", 1.0, time_boot_ms=220)
        assert m is not None and v.lockstep_misses == 1
        assert v.counters.counts["lockstep_miss"] == 1


def test_lockstep_subprocess(ports: Any, mh: Any) -> None:
    args = ["--lockstep", "--lockstep-timeout", "0.5", *ports.cli_args(), "--duration", "60"]
    with mh.run_subprocess(args) as proc, mh.client(ports.api_port_base) as c:
        m = c.recv("LOCAL_POSITION_NED", 3.0)
        assert m is not None and m.time_boot_ms == 0
        t_ms = 0
        for _ in range(100):
            _answer(c, t_ms, 0.0)  # disarmed on the ground: thrust irrelevant
            m = c.recv("LOCAL_POSITION_NED", 1.0, time_boot_ms=t_ms + 20)
            assert m is not None, f"no state for {t_ms + 20} ms"
            t_ms += 20
        # No answer: after the timeout the vehicle steps once on its last command and says so.
        text = None
        for _ in range(20):  # other STATUSTEXTs may come first
            text = c.recv("STATUSTEXT", 3.0)
            if text is None or "Lockstep" in text.text:
                break
        assert text is not None and "miss" in text.text
        assert c.recv("LOCAL_POSITION_NED", 3.0, time_boot_ms=t_ms + 20) is not None
        proc.terminate()
        out, _ = proc.communicate(timeout=10)
        assert '"lockstep_miss": ' in out
