"""The fault model (FaultSpec, FaultInjector) and the UDP relay on loopback."""

from __future__ import annotations

import math
import socket
import time
from typing import Any

import pytest
from pymavlink.dialects.v20 import common as mavlink

from mavformation.launch.faults import FaultInjector, FaultSpec
from mavformation.launch.readiness import parse_ready
from mavformation.launch.udp_relay import UdpRelay, parse_address
from tests.support.procs import wait_until

N = 10_000


def _within_3_sigma(count: int, n: int, p: float) -> bool:
    sigma = math.sqrt(n * p * (1.0 - p))
    return abs(count - n * p) <= 3.0 * sigma + 1e-9


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [
        ({"loss": 1.5}, "loss"),
        ({"loss": -0.1}, "loss"),
        ({"duplicate": 2.0}, "duplicate"),
        ({"reorder": -1.0}, "reorder"),
        ({"corrupt": float("nan")}, "corrupt"),
        ({"delay_ms": -1.0}, "delay_ms"),
        ({"jitter_ms": float("inf")}, "jitter_ms"),
        ({"reorder_ms": -5.0}, "reorder_ms"),
        ({"loss": "0.1"}, "loss"),
        ({"loss": True}, "loss"),
    ],
)
def test_spec_rejects_bad_values_naming_the_field(kwargs: dict[str, object], field: str) -> None:
    with pytest.raises(ValueError, match=rf"fault {field}:"):
        FaultSpec(**kwargs)  # type: ignore[arg-type]


def test_spec_defaults_are_inactive_and_ints_are_accepted() -> None:
    assert not FaultSpec().active
    s = FaultSpec(loss=0, delay_ms=5)
    assert s.active and isinstance(s.delay_ms, float)
    assert FaultSpec(loss=0.2, jitter_ms=50).describe() == "loss=0.2 jitter_ms=50"


def test_injector_statistics_match_the_rates_within_3_sigma() -> None:
    spec = FaultSpec(loss=0.2, delay_ms=10, jitter_ms=50, duplicate=0.05, reorder=0.1, corrupt=0.03)
    inj = FaultInjector(spec, seed=1)
    delays: list[float] = []
    flipped = 0
    for _ in range(N):
        for d in inj.decide(40):
            delays.append(d.delay_s)
            if d.flip_at is not None:
                assert 0 <= d.flip_at < 40 and 1 <= d.flip_mask <= 255
                flipped += 1
    c = inj.counters()
    print("injector over 10 000 packets:", c)
    assert c["packets"] == N
    assert _within_3_sigma(c["dropped"], N, 0.2)
    kept = N - c["dropped"]
    assert _within_3_sigma(c["duplicated"], kept, 0.05)
    assert _within_3_sigma(c["reordered"], kept, 0.1)
    assert c["delivered"] == kept + c["duplicated"] == len(delays)
    assert _within_3_sigma(c["corrupted"], len(delays), 0.03) and flipped == c["corrupted"]
    # delay = 10 ms + U(0, 50 ms) (+ 30 ms when reordered)
    assert min(delays) >= 0.010 and max(delays) <= 0.010 + 0.050 + 0.030 + 1e-12
    plain_mean = 0.010 + 0.025 + 0.030 * c["reordered"] / len(delays)
    sigma_mean = 0.050 / math.sqrt(12) / math.sqrt(len(delays))
    assert abs(sum(delays) / len(delays) - plain_mean) < 4 * sigma_mean + 1e-3


def test_injector_is_deterministic_with_a_seed() -> None:
    spec = FaultSpec(loss=0.3, jitter_ms=20, duplicate=0.1, corrupt=0.1)

    def run(seed: int) -> list[tuple[object, ...]]:
        inj = FaultInjector(spec, seed=seed)
        return [inj.decide(10) for _ in range(500)]

    assert run(7) == run(7)
    assert run(7) != run(8)


def test_delivery_flips_exactly_one_byte() -> None:
    inj = FaultInjector(FaultSpec(corrupt=1.0), seed=3)
    data = bytes(range(32))
    for _ in range(100):
        (d,) = inj.decide(len(data))
        out = d.apply(data)
        assert len(out) == len(data)
        assert sum(x != y for x, y in zip(out, data, strict=True)) == 1


def test_parse_address() -> None:
    assert parse_address("127.0.0.1:26001") == ("127.0.0.1", 26001)
    assert parse_address("26001") == ("127.0.0.1", 26001)
    with pytest.raises(ValueError, match="HOST:PORT"):
        parse_address("localhost:x")


# --- the relay on loopback --------------------------------------------------------------------


class _Pair:
    """A 'vehicle' socket sending to the relay and an 'agent' socket the relay forwards to."""

    def __init__(self) -> None:
        self.agent = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.agent.bind(("127.0.0.1", 0))
        self.vehicle = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.vehicle.bind(("127.0.0.1", 0))
        for s in (self.agent, self.vehicle):
            s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 21)

    def close(self) -> None:
        self.agent.close()
        self.vehicle.close()


def _recv_all(sock: socket.socket, quiet_s: float) -> list[tuple[float, bytes]]:
    out = []
    sock.settimeout(quiet_s)
    while True:
        try:
            data = sock.recv(65535)
        except TimeoutError:
            return out
        out.append((time.monotonic(), data))


@pytest.fixture
def pair():  # type: ignore[no-untyped-def]
    p = _Pair()
    yield p
    p.close()


def _relay(pair: _Pair, fwd: FaultSpec, rev: FaultSpec | None = None, seed: int = 5) -> UdpRelay:
    return UdpRelay(("127.0.0.1", 0), pair.agent.getsockname(), fwd, rev, seed=seed).start()


def test_relay_loss_and_duplication_measured(pair: _Pair) -> None:
    n = 2000
    spec = FaultSpec(loss=0.2, duplicate=0.1)
    relay = _relay(pair, spec)
    try:
        for i in range(n):
            pair.vehicle.sendto(i.to_bytes(4, "big"), relay.listen_addr)
            if i % 100 == 99:
                time.sleep(0.005)  # let the relay drain: socket buffers are not the fault model
        got = _recv_all(pair.agent, 0.5)
    finally:
        relay.close()
    c = relay.counters()["forward"]
    ids = [int.from_bytes(d, "big") for _, d in got]
    unique = len(set(ids))
    dup = len(ids) - unique
    print(f"relay: sent {n}, received {len(ids)} ({unique} distinct, {dup} copies); {c}")
    assert c["rx"] == n and c["tx"] == len(ids) and c["tx_errors"] == 0
    assert unique == n - c["dropped"] and dup == c["duplicated"]
    assert _within_3_sigma(c["dropped"], n, 0.2)
    assert _within_3_sigma(dup, n - c["dropped"], 0.1)


def test_relay_delay_and_replies_reach_the_vehicle(pair: _Pair) -> None:
    relay = _relay(pair, FaultSpec(delay_ms=40, jitter_ms=20), FaultSpec(delay_ms=10))
    try:
        lat = []
        for i in range(40):
            t0 = time.monotonic()
            pair.vehicle.sendto(b"ping%d" % i, relay.listen_addr)
            pair.agent.settimeout(1.0)
            data, addr = pair.agent.recvfrom(100)
            lat.append(time.monotonic() - t0)
            assert data == b"ping%d" % i
            pair.agent.sendto(b"pong", addr)  # the agent replies to where the datagram came from
            pair.vehicle.settimeout(1.0)
            reply, raddr = pair.vehicle.recvfrom(100)
            assert reply == b"pong" and raddr == relay.listen_addr
    finally:
        relay.close()
    lat.sort()
    print(f"relay one-way latency: min {lat[0] * 1e3:.1f} ms, max {lat[-1] * 1e3:.1f} ms")
    assert lat[0] >= 0.040
    assert lat[len(lat) // 2] < 0.040 + 0.020 + 0.030  # median within the jitter + slack


def test_relay_jitter_reorders(pair: _Pair) -> None:
    relay = _relay(pair, FaultSpec(jitter_ms=50))
    try:
        for i in range(200):
            pair.vehicle.sendto(i.to_bytes(4, "big"), relay.listen_addr)
            time.sleep(0.002)
        got = _recv_all(pair.agent, 0.3)
    finally:
        relay.close()
    ids = [int.from_bytes(d, "big") for _, d in got]
    inversions = sum(1 for a, b in zip(ids, ids[1:], strict=False) if b < a)
    print(f"relay jitter 50 ms: {len(ids)} received, {inversions} adjacent inversions")
    assert sorted(ids) == list(range(200)) and inversions > 10


def test_corrupted_mavlink_frames_arrive_and_fail_the_crc(pair: _Pair) -> None:
    relay = _relay(pair, FaultSpec(corrupt=0.5), seed=11)
    tx = mavlink.MAVLink(None, 1, 1)
    n = 300
    try:
        for i in range(n):
            msg = mavlink.MAVLink_local_position_ned_message(i, 1.0 * i, 2.0, -3.0, 0.1, 0.2, 0.3)
            pair.vehicle.sendto(msg.pack(tx), relay.listen_addr)
            tx.seq = (tx.seq + 1) % 256
            if i % 50 == 49:
                time.sleep(0.005)
        got = _recv_all(pair.agent, 0.5)
    finally:
        relay.close()
    c = relay.counters()["forward"]
    good = bad = 0
    for _, data in got:
        rx = mavlink.MAVLink(None, 255, 0)
        rx.robust_parsing = True
        msgs = rx.parse_buffer(data) or []
        ok = [m for m in msgs if m.get_type() == "LOCAL_POSITION_NED"]
        good += len(ok)
        bad += 0 if ok else 1
    print(f"corrupt 0.5: {len(got)} datagrams arrived, {good} parsed, {bad} rejected; {c}")
    assert len(got) == n  # corrupted datagrams still reach the far side
    assert bad == c["corrupted"] and good == n - c["corrupted"]
    assert _within_3_sigma(c["corrupted"], n, 0.5)


# --- the Zenoh bus's receive path -------------------------------------------------------------


def _free_endpoint() -> str:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return f"tcp/127.0.0.1:{s.getsockname()[1]}"


def _met(bus: Any, base: dict[str, int] | None = None) -> int:
    """Samples the bus's fault filter has met (dropped, or passed as copies), from ``base``."""
    c = {k: v - (base or {}).get(k, 0) for k, v in bus.counters().items()}
    return c["fault_dropped"] + c["fault_delayed"] - c["fault_duplicated"]


def _delivered(bus: Any, base: dict[str, int]) -> bool:
    """Every copy the fault filter delayed (from ``base``) has been delivered and decoded."""
    c = {k: v - base.get(k, 0) for k, v in bus.counters().items()}
    return c["accepted"] + c["out_of_order"] + c["duplicate"] == c["fault_delayed"]


def _through(bus: Any, base: dict[str, int], published: int) -> bool:
    """Every one of ``published`` samples (counted from ``base``) has met the fault filter and
    every copy it delayed has been delivered and decoded."""
    return _met(bus, base) == published and _delivered(bus, base)


def _within(pred: Any, timeout_s: float) -> bool:
    deadline = time.monotonic() + timeout_s
    while not pred():
        if time.monotonic() >= deadline:
            return False
        time.sleep(0.002)
    return True


def test_zenoh_bus_receive_faults_drop_delay_and_count() -> None:
    import numpy as np

    from mavformation.adapters.zenoh.bus import ZenohNeighbourBus
    from mavformation.adapters.zenoh.config import mesh_peer_configs
    from mavformation.agent.ports import NeighbourState, SimClock

    cfg_a, cfg_b = mesh_peer_configs([_free_endpoint(), _free_endpoint()])
    spec = FaultSpec(loss=0.2, delay_ms=20, jitter_ms=50, duplicate=0.05)
    clock = SimClock()
    a = ZenohNeighbourBus(1, "faults", cfg_a, clock)
    b = ZenohNeighbourBus(2, "faults", cfg_b, clock, faults=spec, fault_seed=3)
    try:

        def st(seq: int) -> NeighbourState:
            return NeighbourState(1, 0.02 * seq, np.array([seq, 0.0, 2.0]), np.zeros(3), seq)

        deadline = time.monotonic() + 10.0
        seq = 0
        while True:  # one state at a time until the fault filter meets one: the route is up, and
            # (in order) no earlier state is still on its way
            assert time.monotonic() < deadline, "states never reached the fault filter"
            before = _met(b)
            a.publish(st(seq))
            seq += 1
            if _within(lambda: _met(b) > before, 0.1):  # noqa: B023 (called at once)
                break
        wait_until(lambda: _delivered(b, {}), 5.0, "the delayed priming copies delivered")
        base = b.counters()
        n = 500
        t_sent: dict[int, float] = {}
        first_seen: dict[int, float] = {}
        for i in range(seq, seq + n):
            t_sent[i] = time.monotonic()
            a.publish(st(i))
            time.sleep(0.004)
            s = b.neighbours().get(1)
            if s is not None and s.seq not in first_seen:
                first_seen[s.seq] = time.monotonic()
        wait_until(lambda: _through(b, base, n), 5.0, f"{n} states through the faults")
        c = {k: v - base.get(k, 0) for k, v in b.counters().items()}
    finally:
        a.close()
        b.close()
    print(f"bus faults over {n} samples: {c}")
    assert c["fault_dropped"] + c["fault_delayed"] - c["fault_duplicated"] == n
    assert _within_3_sigma(c["fault_dropped"], n, 0.2)
    # every delivered copy went through the decoder: accepted, older than the latest, or the
    # latest again (a duplicated copy right behind its original)
    assert c["accepted"] + c["out_of_order"] + c["duplicate"] == c["fault_delayed"]
    assert c["out_of_order"] > 0  # 50 ms of jitter at 4 ms spacing reorders
    lat = sorted(first_seen[k] - t_sent[k] for k in first_seen if k in t_sent)
    assert lat and lat[0] >= 0.020


# --- command-line flags -----------------------------------------------------------------------


def test_swarm_and_agent_fault_flags_build_the_specs() -> None:
    from mavformation.cli.main import build_parser
    from mavformation.launch.swarm import fault_flags
    from mavformation.launch.udp_relay import fault_spec_from_args

    p = build_parser()
    args = p.parse_args(
        ["swarm", "s.toml", "--mavlink-loss", "0.1", "--zenoh-loss", "0.2", "--zenoh-jitter-ms",
         "50", "--fault-seed", "3"]
    )  # fmt: skip
    assert fault_spec_from_args(args, "mavlink-") == FaultSpec(loss=0.1)
    z = fault_spec_from_args(args, "zenoh-")
    assert z == FaultSpec(loss=0.2, jitter_ms=50.0) and args.fault_seed == 3
    # the launcher hands the Zenoh spec to each agent as flags: a round trip
    agent_args = p.parse_args(["agent", "s.toml", "--vehicle-id", "1", *fault_flags("zenoh-", z)])
    assert fault_spec_from_args(agent_args, "zenoh-") == z
    bad = p.parse_args(["swarm", "s.toml", "--mavlink-loss", "1.5"])
    with pytest.raises(ValueError, match=r"--mavlink-.*fault loss: a probability"):
        fault_spec_from_args(bad, "mavlink-")


def test_relay_command_line_runs_and_reports(pair: _Pair) -> None:
    import json
    import subprocess
    import sys

    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    agent_port = pair.agent.getsockname()[1]
    cmd = [sys.executable, "-m", "mavformation.launch.udp_relay", "--listen", str(port),
           "--forward", f"127.0.0.1:{agent_port}", "--loss", "0.5", "--seed", "1"]  # fmt: skip
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, text=True)
    try:
        assert proc.stdout is not None
        assert parse_ready(proc.stdout.readline())["ready"] == "relay"  # type: ignore[index]
        for i in range(200):
            pair.vehicle.sendto(b"%d" % i, ("127.0.0.1", port))
        got = _recv_all(pair.agent, 0.5)
        proc.terminate()
        out, _ = proc.communicate(timeout=5)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(5)
    c = json.loads(out.strip().splitlines()[-1])["relay"]["forward"]
    print(f"relay CLI, loss 0.5: {c}")
    assert proc.returncode == 0 and c["rx"] == 200 and c["tx"] == len(got)
    assert _within_3_sigma(c["dropped"], 200, 0.5)


def test_relay_command_line_rejects_bad_flags() -> None:
    import subprocess
    import sys

    cmd = [sys.executable, "-m", "mavformation.launch.udp_relay", "--listen", "26999", "--forward",
           "127.0.0.1:26998", "--jitter-ms", "-3"]  # fmt: skip
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=30)
    assert r.returncode == 2 and "fault jitter_ms" in r.stderr and "Traceback" not in r.stderr
