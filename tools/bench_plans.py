"""Payload v3 (the shared plan) against v1/v2: size, codec time, and the Zenoh round trip between
two peer buses on loopback at 50 Hz, v2 and v3 in alternate rounds (docs/zenoh.md):

    unshare -n bash -c 'ip link set lo up; .venv/bin/python tools/bench_plans.py \
        --out docs/avoidance_shared_plans.md'
"""

from __future__ import annotations

import argparse
import os
import socket
import time
import timeit
from pathlib import Path

import numpy as np

from mavformation.adapters.zenoh import wire
from mavformation.adapters.zenoh.bus import ZenohNeighbourBus
from mavformation.adapters.zenoh.config import mesh_peer_configs
from mavformation.agent.ports import NeighbourState, SimClock
from mavformation.core.separation import PLAN_STRIDE_STEPS

POS = np.array([12.0, -3.0, 2.0])
VEL = np.array([0.5, 0.1, 0.0])
DT_S = PLAN_STRIDE_STEPS * 0.02
PLAN = POS + VEL * (np.arange(1, 10) * DT_S)[:, None]  # N = 80: 9 points


def state(k: int, vid: int, version: int) -> NeighbourState:
    leg = (0, False) if version == 1 else (1, False)
    plan = PLAN if version == 3 else None
    return NeighbourState(vid, k * 0.02, POS, VEL, k, *leg, plan, DT_S if plan is not None else 0.0)


def codec_us(version: int, n: int = 20000) -> tuple[float, float]:
    s = state(1, 1, version)
    buf = wire.encode_state(s)
    enc = min(timeit.repeat(lambda: wire.encode_state(s), number=n, repeat=5)) / n * 1e6
    dec = min(timeit.repeat(lambda: wire.decode_state(buf), number=n, repeat=5)) / n * 1e6
    return enc, dec


def peer_pair() -> tuple[ZenohNeighbourBus, ZenohNeighbourBus]:
    """Two Zenoh peer buses (vehicles 1 and 2) on free loopback ports, once each sees the other
    (or after 5 s); the caller closes both."""
    ports = []
    for _ in range(2):
        with socket.socket() as s:
            s.bind(("127.0.0.1", 0))
            ports.append(s.getsockname()[1])
    cfgs = mesh_peer_configs([f"tcp/127.0.0.1:{p}" for p in ports])
    a = ZenohNeighbourBus(1, "bench", cfgs[0], SimClock())
    b = ZenohNeighbourBus(2, "bench", cfgs[1], SimClock())
    a.wait_present([2], 5.0)
    b.wait_present([1], 5.0)
    return a, b


def round_trip_ms(
    a: ZenohNeighbourBus, b: ZenohNeighbourBus, k: int, sa: NeighbourState, sb: NeighbourState
) -> float | None:
    """a publishes step ``k`` (``sa``), b answers it (``sb``): the round trip in ms, None when
    either leg is lost within 1 s; paced to one round per 20 ms (50 Hz)."""
    t0 = time.perf_counter()
    rtt_ms = None
    a.publish(sa)
    if b.wait_for_step(k, [1], 1.0):
        b.publish(sb)
        if a.wait_for_step(k, [2], 1.0):
            rtt_ms = (time.perf_counter() - t0) * 1e3
    time.sleep(max(0.0, 0.02 - (time.perf_counter() - t0)))
    return rtt_ms


def round_trips(rounds: int, per_round: int) -> dict[int, list[float]]:
    """Round-trip times (ms) per payload version, v2 and v3 alternating round by round."""
    a, b = peer_pair()
    out: dict[int, list[float]] = {2: [], 3: []}
    try:
        k = 0
        for r in range(rounds):
            version = 2 if r % 2 == 0 else 3
            for i in range(per_round + 5):
                k += 1
                rtt_ms = round_trip_ms(a, b, k, state(k, 1, version), state(k, 2, version))
                if rtt_ms is not None and i >= 5:
                    out[version].append(rtt_ms)
    finally:
        a.close()
        b.close()
    return out


def page(rounds: int, per_round: int) -> str:
    load0 = os.getloadavg()[0]
    sizes = {v: len(wire.encode_state(state(1, 1, v))) for v in (1, 2, 3)}
    codec = {v: codec_us(v) for v in (1, 2, 3)}
    rtt = round_trips(rounds, per_round)
    load1 = os.getloadavg()[0]
    lines = [
        "# Shared plans: payload v3 measured",
        "",
        "Written by `unshare -n bash -c 'ip link set lo up; .venv/bin/python tools/bench_plans.py "
        "--out docs/avoidance_shared_plans.md'` (docs/zenoh.md, docs/mpc.md). The plan: 9 points "
        f"(every {PLAN_STRIDE_STEPS}th of N = 80 predicted positions, {DT_S:g} s apart). Round "
        "trip: two Zenoh peer buses on loopback at 50 Hz, v2 and v3 payloads in alternate "
        f"rounds of {per_round} ({rounds} rounds); load average {load0:.1f} at the start, "
        f"{load1:.1f} at the end, on this shared 2-core machine.",
        "",
        "| payload | bytes | encode (us) | decode (us) | round trip p50 (ms) | p99 (ms) |",
        "| --- | --- | --- | --- | --- | --- |",
    ]
    for v in (1, 2, 3):
        enc, dec = codec[v]
        r = rtt.get(v)
        p50 = f"{np.percentile(r, 50):.3f}" if r else "—"
        p99 = f"{np.percentile(r, 99):.3f}" if r else "—"
        lines.append(f"| v{v} | {sizes[v]} | {enc:.2f} | {dec:.2f} | {p50} | {p99} |")
    return "\n".join(lines) + "\n"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--out", type=Path, help="write the page here (else print it)")
    ap.add_argument("--rounds", type=int, default=10)
    ap.add_argument("--per-round", type=int, default=100)
    args = ap.parse_args()
    text = page(args.rounds, args.per_round)
    if args.out is None:
        print(text)
    else:
        args.out.write_text(text)


if __name__ == "__main__":
    main()
