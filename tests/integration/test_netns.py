"""Several hosts: each vehicle + agent in its own network namespace, joined by a Zenoh router.

Like the paper's three computers on Ethernet. The test makes four namespaces of its own: a
router "host" and three vehicle "hosts", each vehicle host joined to the router host by its own
veth pair on its own private subnet (10.231.<i>.0/24: router side .1, vehicle side .2). The
router host does not forward IP (a new namespace's default), and the vehicle hosts have no
route beyond their own subnet, so the agents can reach each other only through the Zenoh router
(``mavformation router``, listening on the three router-side addresses); they run in client
mode, connected to it alone. Each vehicle host runs its own ``sim-vehicles --spec`` with that
vehicle only and its agent (MAVLink on the host's loopback).

Mission: paper_fig9b cut to 10.5 s in real time (the push on vehicle 2 from 8 s kept). Checked as
in test_swarm_realtime.py: vehicle 2 keeps 1.45 m - 3 cm from vehicle 1 along y while its rule is
on, every vehicle within 5 cm of its reference on [7, 8) s. Each host's vehicle clock starts
when its sim-vehicles is ready, so the hosts' mission clocks differ by the spread of those
starts (printed; real hosts would share NTP/PTP time): it shifts each vehicle's reference along
x only, which the y rule does not see.

Skipped, with the reason, where namespaces cannot be made (not root, no ``ip``, no netns).
Every namespace is deleted in a ``finally``, after every process in it has been stopped.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from mavformation.scenario.load import load_scenario
from tests.support.procs import ready_lines

pytestmark = [pytest.mark.integration, pytest.mark.timeout(180)]

DURATION_S = 10.5  # the push's dip is all in [8, 10) s (test_swarm_realtime.py: DURATION_S)
LEAD_S = 6.0  # vehicle seconds before t = 0: three agents start on two cores, via a router
SEP_TOL_M = 0.03
CONVERGED_M = 0.05
ROUTER_PORT = 7447  # inside the router's own namespace: no clash possible


def _ip(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(["ip", *args], check=True, capture_output=True, text=True, timeout=10)


@dataclass
class Hosts:
    router: str
    vehicles: dict[int, str]  # vehicle id -> namespace

    def router_addr(self, vid: int) -> str:
        return f"10.231.{vid}.1"

    def vehicle_addr(self, vid: int) -> str:
        return f"10.231.{vid}.2"


@pytest.fixture
def hosts() -> Iterator[Hosts]:
    if os.geteuid() != 0:
        pytest.skip("network namespaces need root (ip netns add)")
    if shutil.which("ip") is None:
        pytest.skip("the ip tool (iproute2) is not installed")
    tag = f"mf{os.getpid() % 100000}"
    h = Hosts(f"{tag}r", {vid: f"{tag}v{vid}" for vid in (1, 2, 3)})
    made: list[str] = []
    try:
        try:
            _ip("netns", "add", h.router)
        except subprocess.CalledProcessError as exc:
            pytest.skip(f"ip netns add failed: {exc.stderr.strip()}")
        made.append(h.router)
        _ip("-n", h.router, "link", "set", "lo", "up")
        for vid, ns in h.vehicles.items():
            _ip("netns", "add", ns)
            made.append(ns)
            _ip("-n", ns, "link", "set", "lo", "up")
            # The pair is created inside the router namespace, its peer moved straight into
            # the vehicle's: nothing is added outside the namespaces made here.
            _ip("-n", h.router, "link", "add", f"vr{vid}", "type", "veth", "peer", "name",
                "eth0", "netns", ns)  # fmt: skip
            _ip("-n", h.router, "addr", "add", f"{h.router_addr(vid)}/24", "dev", f"vr{vid}")
            _ip("-n", h.router, "link", "set", f"vr{vid}", "up")
            _ip("-n", ns, "addr", "add", f"{h.vehicle_addr(vid)}/24", "dev", "eth0")
            _ip("-n", ns, "link", "set", "eth0", "up")
        yield h
    finally:
        for ns in reversed(made):
            subprocess.run(["ip", "netns", "del", ns], capture_output=True, timeout=10)


def test_formation_flies_across_hosts_through_a_router(
    hosts: Hosts, tmp_path: Path, sil: SimpleNamespace
) -> None:
    src = sil.scenario_variant(sil.FIG9B, tmp_path / "fig9b_10s.toml", duration_s=DURATION_S)
    sc = load_scenario(src)
    ports = sil.port_block(5)  # the same block on every host: each has its own loopback
    swarm = "it-netns"
    out = tmp_path / "run"
    procs = sil.Procs()
    try:
        listen = [f"tcp/{hosts.router_addr(v)}:{ROUTER_PORT}" for v in hosts.vehicles]
        rcmd = [sil.PY, "-m", "mavformation.cli", "router"]
        for ep in listen:
            rcmd += ["--listen", ep]
        router = procs.start("router", ["ip", "netns", "exec", hosts.router, *rcmd],
                             out / "router.log", tier=1)  # fmt: skip
        sil.wait_until(
            lambda: "zenoh router listening on" in router.text() or not router.alive(),
            30,
            "the router",
        )
        assert router.alive(), router.text()

        sims = {}
        for vid, ns in hosts.vehicles.items():
            spec = sil.write_spec(sc, tmp_path / f"vehicle_{vid}.json", LEAD_S, only=vid)
            cmd = ["ip", "netns", "exec", ns, *sil.vehicles_cmd(spec, ports)]
            sims[vid] = procs.start(f"sim-vehicles_{vid}", cmd, out / f"sim_{vid}.log", tier=1)
        ready: dict[int, float] = {}

        def all_ready() -> bool:
            for vid, p in sims.items():
                assert p.alive(), p.text()
                if vid not in ready and ready_lines(p.text()):
                    ready[vid] = time.monotonic()
            return len(ready) == len(sims)

        sil.wait_until(all_ready, 30, "every host's sim-vehicles ready", poll_s=0.005)
        spread_s = max(ready.values()) - min(ready.values())
        agents = {}
        for vid, ns in hosts.vehicles.items():
            router_ep = f"tcp/{hosts.router_addr(vid)}:{ROUTER_PORT}"
            cmd = sil.agent_cmd(
                src,
                vid,
                ports.api_port_base,
                swarm,
                out,
                LEAD_S,
                connect=(router_ep,),
                mode="client",
            )
            agents[vid] = procs.start(
                f"agent_{vid}", ["ip", "netns", "exec", ns, *cmd], out / f"agent_{vid}.log"
            )
        t0 = time.monotonic()
        for vid, p in agents.items():
            try:
                p.popen.wait(timeout=LEAD_S + DURATION_S + 40 - (time.monotonic() - t0))
            except subprocess.TimeoutExpired:
                pytest.fail(f"agent {vid} did not finish the mission:\n{p.text()[-3000:]}")
        codes = {vid: p.popen.returncode for vid, p in agents.items()}
        print(f"hosts' vehicle clocks started within {spread_s * 1e3:.0f} ms; agents exit {codes}")
        assert all(rc == 0 for rc in codes.values()), {
            v: p.text()[-2000:] for v, p in agents.items()
        }
    finally:
        procs.stop_all()

    tracks = {}
    for vid in hosts.vehicles:
        tr = sil.read_tracks(out / f"agent_{vid}.csv")[vid]
        tracks[vid] = tr[tr[:, 0] > 0.0]  # the mission proper (see test_swarm_realtime.py)
        log = sil.read_agent_log(out / f"agent_{vid}.log")
        assert log.done is not None and log.bus is not None
        lat = log.done["latency_ms"]
        print(
            f"agent {vid} (host {hosts.vehicle_addr(vid)}): {log.bus['accepted']} neighbour"
            f" states via the router, step latency p50 {lat['p50_ms']:.2f} ms"
            f" p99 {lat['p99_ms']:.2f} ms, own states missed {log.done.get('own_missed', 'n/a')}"
        )
        assert log.bus["accepted"] > 0.75 * 2 * DURATION_S * 50  # both neighbours, all along

    rule = next(r for r in sc.vehicles[1].collision if r.enabled)
    a, b = tracks[2], tracks[rule.neighbour_id]
    _, ia, ib = np.intersect1d(a[:, 0], b[:, 0], return_indices=True)
    on = a[ia, 0] >= rule.active_from_s
    sep = float(np.min(np.abs(a[ia][on, 2] - b[ib][on, 2])))
    y2 = float(a[a[:, 0] >= rule.active_from_s, 2].min())
    print(
        f"vehicle 2 vs 1: min |y2 - y1| {sep:.4f} m (D = {rule.d_m[1]} m, tolerance {SEP_TOL_M});"
        f" vehicle 2 min y {y2:.4f} m"
    )
    assert sep >= rule.d_m[1] - SEP_TOL_M
    assert y2 >= 3.45 - SEP_TOL_M
    for vid, tr in tracks.items():
        w = (tr[:, 0] >= 7.0) & (tr[:, 0] < 8.0)
        err = np.linalg.norm(tr[w, 1:4] - tr[w, 4:7], axis=1)
        print(f"vehicle {vid}: max tracking error on [7, 8) s = {err.max() * 100:.2f} cm")
        assert w.sum() >= 25
        assert err.max() <= CONVERGED_M
