"""MAVLink framing per lockstep step, pymavlink's codec against mavlink_common/frame_codec.py.

One vehicle-step of Fig 9(b)'s lockstep swarm on its API link: the vehicle sends the step's
streams at their default rates (LOCAL_POSITION_NED, ATTITUDE_QUATERNION, ATTITUDE every step,
and the slower ones in their share) and parses the agent's SET_ATTITUDE_TARGET; the agent parses
those datagrams and packs its answer. Both ways are timed in the same process, interleaved
(CPU time, median of rounds), so the machine's load enters both alike: the part of the SIL
step's CPU that the framing change took away.

    .venv/bin/python tools/bench_mavlink_codec.py [--steps 2000] [--rounds 7]
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import time
from collections.abc import Callable
from typing import Any

from pymavlink.dialects.v20 import common as mavlink

from mavlink_common.frame_codec import pack_v2
from mavlink_common.framing import FrameParser


def _step_messages(k: int) -> list[Any]:
    """The API link's messages of step k (50 Hz streams every step; 10, 5, 1 Hz ones in turn)."""
    t = 20 * k
    out = [
        mavlink.MAVLink_attitude_quaternion_message(t, 0.99, 0.01, -0.02, 0.1, 0.01, 0.02, 0.0),
        mavlink.MAVLink_attitude_message(t, 0.02, -0.04, 0.2, 0.01, 0.02, 0.0),
        mavlink.MAVLink_local_position_ned_message(t, 1.5 + k * 1e-3, -2.0, -2.0, 0.5, 0.0, 0.01),
    ]
    if k % 5 == 0:
        out.append(mavlink.MAVLink_attitude_target_message(t, 7, [1, 0, 0, 0], 0, 0, 0, 0.5))
    if k % 10 == 0:
        out.append(mavlink.MAVLink_gps_raw_int_message(t * 1000, 3, 473977420, 85455940, 2000,
                                                       100, 100, 100, 0, 10))  # fmt: skip
    if k % 50 == 0:
        out.append(mavlink.MAVLink_sys_status_message(0, 0, 0, 0, 12000, -1, 90, 0, 0, 0, 0, 0, 0))
    return out


def _setpoint(k: int) -> Any:
    return mavlink.MAVLink_set_attitude_target_message(
        20 * k, 1, 1, 7, [0.99, 0.01, -0.02, 0.1], 0.0, 0.0, 0.0, 0.52
    )


def _ways(steps: int) -> dict[str, Callable[[], None]]:
    tx = mavlink.MAVLink(None, 1, 1)  # the vehicle's send codec
    agent_tx = mavlink.MAVLink(None, 245, 190)
    sent = [[bytes(m.pack(tx)) for m in _step_messages(k)] for k in range(steps)]
    answers = [bytes(_setpoint(k).pack(agent_tx)) for k in range(steps)]
    msgs = [_step_messages(k) for k in range(steps)]
    sps = [_setpoint(k) for k in range(steps)]
    agent_rx, vehicle_rx = FrameParser(245, 190, True), FrameParser(1, 1, True)

    def agent(parse: Callable[[bytes], Any], pack: Callable[[Any], Any]) -> Callable[[], None]:
        def run() -> None:
            for k in range(steps):
                for d in sent[k]:
                    parse(d)
                pack(sps[k])

        return run

    def vehicle(parse: Callable[[bytes], Any], pack: Callable[[Any], Any]) -> Callable[[], None]:
        def run() -> None:
            for k in range(steps):
                for m in msgs[k]:
                    pack(m)
                parse(answers[k])

        return run

    def fast(codec: Any) -> Callable[[Any], Any]:
        return lambda m: pack_v2(m, codec.seq, codec.srcSystem, codec.srcComponent)

    return {
        "agent/pymavlink": agent(agent_rx.parse_slow, lambda m: m.pack(agent_tx)),
        "agent/frame_codec": agent(agent_rx.parse, fast(agent_tx)),
        "vehicle/pymavlink": vehicle(vehicle_rx.parse_slow, lambda m: m.pack(tx)),
        "vehicle/frame_codec": vehicle(vehicle_rx.parse, fast(tx)),
    }


def codec_us_per_step(steps: int = 2000, rounds: int = 7) -> dict[str, Any]:
    """CPU us per vehicle-step of each side's framing, both codecs, median of ``rounds``."""
    ways = _ways(steps)
    times: dict[str, list[float]] = {k: [] for k in ways}
    for _ in range(rounds):
        for name, run in ways.items():
            c0 = time.process_time()
            run()
            times[name].append(1e6 * (time.process_time() - c0) / steps)
    out: dict[str, Any] = {k: round(statistics.median(v), 1) for k, v in times.items()}
    for side in ("agent", "vehicle"):
        out[f"{side}/ratio"] = round(out[f"{side}/pymavlink"] / out[f"{side}/frame_codec"], 2)
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--steps", type=int, default=2000)
    ap.add_argument("--rounds", type=int, default=7)
    a = ap.parse_args()
    print(json.dumps(codec_us_per_step(a.steps, a.rounds), indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
