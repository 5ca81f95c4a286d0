"""ZenohNeighbourBus on real zenoh sessions over 127.0.0.1 (multicast scouting off everywhere)."""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator
from concurrent.futures import ThreadPoolExecutor

import numpy as np
import pytest
import zenoh

from mavformation.adapters.zenoh import wire
from mavformation.adapters.zenoh.bus import ZenohNeighbourBus
from mavformation.adapters.zenoh.config import (
    ZenohSessionConfig,
    build_zenoh_config,
    loopback_peer_configs,
    mesh_peer_configs,
)
from mavformation.agent.ports import InMemoryBus, NeighbourBus, NeighbourState, SimClock
from mavformation.launch.router import READY_PREFIX, run_router

SWARM = "test"
REPO = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))


def free_endpoint() -> str:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return f"tcp/127.0.0.1:{s.getsockname()[1]}"


def state(vid: int, seq: int, t_s: float = 0.0, x: float = 0.0) -> NeighbourState:
    return NeighbourState(
        vehicle_id=vid,
        t_s=t_s,
        pos_enu_m=np.array([x, 1.0, 2.0]),
        vel_enu_m_s=np.array([0.1, 0.0, -0.1]),
        seq=seq,
    )


def wait_until(pred: Callable[[], bool], timeout_s: float = 5.0) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if pred():
            return True
        time.sleep(0.01)
    return pred()


def publish_until_seen(sender: ZenohNeighbourBus, receivers: list[ZenohNeighbourBus]) -> int:
    """Publish rising seqs until every receiver holds one (routes are ready); return last seq."""
    seq = 0
    deadline = time.monotonic() + 5.0
    while time.monotonic() < deadline:
        sender.publish(state(sender.own_id, seq))
        if all(sender.own_id in r.neighbours() for r in receivers):
            return seq
        seq += 1
        time.sleep(0.02)
    raise AssertionError(f"vehicle {sender.own_id}'s states never arrived")


@pytest.fixture
def open_buses() -> Iterator[Callable[..., list[ZenohNeighbourBus]]]:
    """Open a full mesh of peer buses (concurrently, like a real launch); all closed afterwards."""
    opened: list[ZenohNeighbourBus] = []

    def _open(ids: list[int], clock: SimClock | None = None, **kw) -> list[ZenohNeighbourBus]:
        configs = mesh_peer_configs([free_endpoint() for _ in ids])
        clk = clock if clock is not None else SimClock()
        with ThreadPoolExecutor(len(ids)) as pool:
            futures = [
                pool.submit(ZenohNeighbourBus, vid, SWARM, cfg, clk, **kw)
                for vid, cfg in zip(ids, configs, strict=True)
            ]
            errors = []
            for f in futures:
                try:
                    opened.append(f.result())
                except Exception as exc:  # keep opening/closing the others
                    errors.append(exc)
        if errors:
            raise errors[0]
        buses = opened[-len(ids) :]
        for b in buses:
            assert b.wait_present([v for v in ids if v != b.own_id], 5.0)
        return buses

    yield _open
    for b in opened:
        b.close()


@pytest.fixture
def injector() -> Iterator[tuple[ZenohNeighbourBus, zenoh.Session]]:
    """Bus 1 and a raw zenoh peer session connected to it, to put arbitrary bytes on any key."""
    ep = free_endpoint()
    bus = ZenohNeighbourBus(1, SWARM, ZenohSessionConfig(listen=(ep,)), SimClock())
    try:
        raw = zenoh.open(build_zenoh_config("peer", [], [ep]))
    except Exception:
        bus.close()
        raise
    try:
        # Prime the route: valid states from "vehicle 9" (rising seq) until bus 1 has one.
        key9 = wire.state_key(SWARM, 9)
        for seq in range(250):
            raw.put(key9, wire.encode_state(state(9, seq)))
            if wait_until(lambda: 9 in bus.neighbours(), 0.02):
                break
        assert 9 in bus.neighbours()
        yield bus, raw
    finally:
        raw.close()
        bus.close()


def settle(bus: ZenohNeighbourBus, raw: zenoh.Session) -> None:
    """Send a sentinel after the samples under test: same link, same order, so once it is in,
    everything before it has been processed."""
    seq = 10**6
    raw.put(wire.state_key(SWARM, 9), wire.encode_state(state(9, seq)))
    assert wait_until(lambda: bus.neighbours()[9].seq == seq)


@pytest.fixture(params=["in_memory", "zenoh"])
def pair(request, open_buses) -> tuple[NeighbourBus, NeighbourBus, int]:
    """The shipped fake and the real adapter, for the same contract tests: (a, b, first seq)."""
    if request.param == "in_memory":
        medium: dict[int, NeighbourState] = {}
        return InMemoryBus(1, medium), InMemoryBus(2, medium), 0
    a, b = open_buses([1, 2])
    # Routes ready both ways; states still in flight carry seqs below the returned one.
    return a, b, 1 + max(publish_until_seen(a, [b]), publish_until_seen(b, [a]))


def test_contract_neighbours_hold_the_newest_state_of_others_only(pair) -> None:
    a, b, base = pair
    for seq in range(base, base + 3):
        b.publish(state(2, seq, x=float(seq)))
        a.publish(state(1, seq))
        assert wait_until(lambda s=seq: 2 in a.neighbours() and a.neighbours()[2].seq == s)
    got = a.neighbours()[2]
    assert set(a.neighbours()) == {2} and (got.seq, got.pos_enu_m[0]) == (base + 2, base + 2.0)
    assert wait_until(lambda: set(b.neighbours()) == {1} and b.neighbours()[1].seq == base + 2)


def test_three_peers_see_each_other_not_themselves(open_buses) -> None:
    buses = open_buses([1, 2, 3])
    for b in buses:
        publish_until_seen(b, [o for o in buses if o is not b])
    for b in buses:
        got = b.neighbours()
        assert set(got) == {1, 2, 3} - {b.own_id}
        assert got[next(iter(got))].pos_enu_m[1] == 1.0
        assert b.counters()["own_id"] == 0  # own publications never come back (REMOTE only)
        assert b.present_ids() == {1, 2, 3} - {b.own_id}


def test_spoofed_sender_is_dropped_and_counted(injector) -> None:
    bus, raw = injector
    raw.put(wire.state_key(SWARM, 2), wire.encode_state(state(3, 5)))  # says 3, key says 2
    settle(bus, raw)
    assert 2 not in bus.neighbours() and 3 not in bus.neighbours()
    assert bus.counters()["key_mismatch"] == 1


def test_bad_payloads_are_dropped_by_reason(injector) -> None:
    bus, raw = injector
    key = wire.state_key(SWARM, 2)
    good = wire.encode_state(state(2, 5))
    raw.put(key, good[:2] + b"\x07" + good[3:])  # unknown version
    raw.put(key, b"garbage")  # bad magic
    raw.put(key, good[:20])  # short
    raw.put(key, good + b"!")  # long
    raw.put(wire.state_key(SWARM, 1), wire.encode_state(state(1, 5)))  # our own id
    raw.put(f"mavformation/{SWARM}/vehicles/02/state", good)  # non-canonical key
    raw.delete(key)
    settle(bus, raw)
    c = bus.counters()
    assert (c["version"], c["magic"], c["short"], c["long"]) == (1, 1, 1, 1)
    assert (c["own_id"], c["bad_key"], c["delete"]) == (1, 1, 1)
    assert set(bus.neighbours()) == {9}


def test_out_of_order_and_duplicate_seq_are_dropped(injector) -> None:
    bus, raw = injector
    key = wire.state_key(SWARM, 2)
    for seq, x in ((10, 1.0), (9, 2.0), (10, 3.0), (11, 4.0)):
        raw.put(key, wire.encode_state(state(2, seq, x=x)))
    settle(bus, raw)
    got = bus.neighbours()[2]
    assert (got.seq, got.pos_enu_m[0]) == (11, 4.0)
    assert bus.counters()["out_of_order"] == 2
    assert bus.counters()["duplicate"] == 0  # seq 10 again, but another state: not a repeat


def test_the_last_state_again_is_a_duplicate_not_out_of_order(injector) -> None:
    """A lockstep agent waiting for its neighbours re-publishes its step's state
    (mission_protocol.REPUBLISH_S): a receiver that has it drops the copy as a duplicate, so
    out_of_order keeps meaning a state older than (or shadowing) the last one."""
    bus, raw = injector
    key = wire.state_key(SWARM, 2)
    base = bus.counters()
    for seq in (10, 10, 10, 11, 11, 9):
        raw.put(key, wire.encode_state(state(2, seq, x=float(seq))))
    settle(bus, raw)
    c = {k: v - base[k] for k, v in bus.counters().items()}
    assert (c["accepted"], c["duplicate"], c["out_of_order"]) == (2 + 1, 3, 1)  # + the sentinel
    assert bus.neighbours()[2].seq == 11


def test_stale_neighbours_are_flagged_and_kept(open_buses) -> None:
    clock = SimClock(100.0)
    a, b = open_buses([1, 2], clock=clock, stale_after_s=0.5)
    last = publish_until_seen(b, [a])  # states at t_s = 0: stale at once
    assert a.stale_ids() == {2}
    b.publish(state(2, last + 1, t_s=100.0))
    assert a.wait_for_step(last + 1, [2], 2.0)
    clock.advance(0.4)
    assert a.stale_ids() == set()
    clock.advance(0.2)
    assert a.stale_ids() == {2} and 2 in a.neighbours()
    b.publish(state(2, last + 2, t_s=clock.now_s()))
    assert a.wait_for_step(last + 2, [2], 2.0)
    assert a.stale_ids() == set()
    a.forget(2)
    assert 2 not in a.neighbours()


def test_departed_neighbour_is_flagged_and_its_state_kept(open_buses, capsys) -> None:
    a, b = open_buses([1, 2])
    publish_until_seen(b, [a])
    t0 = time.monotonic()
    b.close()
    assert wait_until(lambda: 2 not in a.present_ids(), 3.0)
    with capsys.disabled():
        print(f"\nliveliness: vehicle 2 gone {1e3 * (time.monotonic() - t0):.1f} ms after close")
    assert 2 in a.neighbours() and a.departed_ids() == {2}
    b.close()  # idempotent


def test_wait_for_step(open_buses) -> None:
    a, b = open_buses([1, 2])
    last = publish_until_seen(b, [a])
    assert not a.wait_for_step(last + 1, [2], 0.2)
    timer = threading.Timer(0.1, lambda: b.publish(state(2, last + 1)))
    timer.start()
    try:
        assert a.wait_for_step(last + 1, [2], 3.0)
    finally:
        timer.cancel()
    with pytest.raises(ValueError):
        a.wait_for_step(0, [1], 0.1)


def test_client_mode_through_a_router_subprocess() -> None:
    ep = free_endpoint()
    code = (
        "from mavformation.launch.router import run_router; "
        f"raise SystemExit(run_router([{ep!r}], None))"
    )
    router = subprocess.Popen(
        [sys.executable, "-c", code], cwd=REPO, stderr=subprocess.PIPE, text=True
    )
    buses: list[ZenohNeighbourBus] = []
    try:
        assert router.stderr is not None
        line = router.stderr.readline()  # blocks until ready (or the router dies: empty line)
        assert line.startswith(READY_PREFIX), line
        cfg = ZenohSessionConfig(mode="client", connect=(ep,))
        for vid in (1, 2):
            buses.append(ZenohNeighbourBus(vid, SWARM, cfg, SimClock()))
        a, b = buses
        assert a.wait_present([2], 5.0) and b.wait_present([1], 5.0)
        publish_until_seen(a, [b])
        publish_until_seen(b, [a])
    finally:
        for bus in buses:
            bus.close()
        router.send_signal(signal.SIGTERM)
        try:
            rc = router.wait(5.0)
        except subprocess.TimeoutExpired:
            router.kill()
            router.wait()
            raise
    assert rc == 0


def test_config_helpers() -> None:
    cfgs = loopback_peer_configs(3, base_port=17000)
    assert cfgs[1].listen == ("tcp/127.0.0.1:17001",)
    assert cfgs[1].connect == ("tcp/127.0.0.1:17000", "tcp/127.0.0.1:17002")
    zc = cfgs[0].to_zenoh_config()
    assert zc.get_json("scouting/multicast/enabled") == "false"
    assert zc.get_json("mode") == '"peer"'
    with pytest.raises(ValueError):
        ZenohSessionConfig(mode="router")  # type: ignore[arg-type]
    with pytest.raises(ValueError):
        ZenohSessionConfig(mode="client")
    with pytest.raises(ValueError):
        ZenohSessionConfig(listen=("127.0.0.1:7447",))


def test_500_lockstep_echoes_each_answered_in_order(open_buses) -> None:
    """A publishes step k, B answers with its step k as soon as it has A's: the lockstep pattern,
    500 rounds back to back, every one answered. (The round trip's latency at 50 Hz is a
    benchmark: tools/bench.py zenoh_latency, `make bench`.)"""
    a, b = open_buses([1, 2])
    base = max(publish_until_seen(a, [b]), publish_until_seen(b, [a])) + 1
    n = 500
    answered: list[int] = []

    def echo() -> None:
        for k in range(base, base + n):
            if not b.wait_for_step(k, [1], 2.0):
                return
            answered.append(b.neighbours()[1].seq)
            b.publish(state(2, k))

    echoer = threading.Thread(target=echo, daemon=True)
    echoer.start()
    for k in range(base, base + n):
        a.publish(state(1, k))
        assert a.wait_for_step(k, [2], 2.0), f"step {k} not answered"
        assert a.neighbours()[2].seq == k
    echoer.join(5.0)
    assert answered == list(range(base, base + n))  # B saw each of A's steps, none skipped
    assert a.counters()["out_of_order"] == b.counters()["out_of_order"] == 0


def test_router_reports_a_busy_port(capsys) -> None:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        port = s.getsockname()[1]
        assert run_router([f"tcp/127.0.0.1:{port}"], None) == 1
    err = capsys.readouterr().err
    assert "could not start" in err and str(port) in err and "/root/.cargo" not in err
