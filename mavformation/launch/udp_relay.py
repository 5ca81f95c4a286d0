"""A UDP relay that injects faults between an agent and its vehicle (or any UDP pair).

    vehicle --> [listen socket L]  --faults "forward"-->  [out socket] --> agent (forward address)
    vehicle <-- [listen socket L]  <--faults "reverse"--  [out socket] <-- agent (replies)

The vehicle is configured to send its API stream to L (``sim-vehicles --api-port-base``); the
relay forwards every datagram to the agent from its own out socket (an ephemeral port), and
sends the agent's replies back from L to the last address the vehicle spoke from. Each
direction has its own ``FaultSpec`` and seeded ``FaultInjector``; delayed datagrams wait in a
time-ordered heap served by the same thread. Counters per direction (the injector's, plus
``rx``, ``tx`` and ``tx_errors``).

    python -m mavformation.launch.udp_relay --listen 127.0.0.1:24540 --forward 127.0.0.1:14540 \
        --loss 0.1 --delay-ms 5 --jitter-ms 20
"""

from __future__ import annotations

import argparse
import heapq
import json
import select
import signal
import socket
import sys
import threading
import time
from dataclasses import dataclass, field

from mavformation.launch.faults import FaultInjector, FaultSpec
from mavformation.launch.readiness import emit_ready

Address = tuple[str, int]


@dataclass
class _Direction:
    injector: FaultInjector
    rx: int = 0
    tx: int = 0
    tx_errors: int = 0

    def counters(self) -> dict[str, int]:
        return {"rx": self.rx, "tx": self.tx, "tx_errors": self.tx_errors,
                **self.injector.counters()}  # fmt: skip


@dataclass(order=True)
class _Pending:
    due_s: float
    order: int
    data: bytes = field(compare=False)
    reverse: bool = field(compare=False)


class UdpRelay:
    """Relay datagrams between ``listen`` (the vehicle side) and ``forward`` (the agent)."""

    def __init__(
        self,
        listen: Address,
        forward: Address,
        forward_faults: FaultSpec | None = None,
        reverse_faults: FaultSpec | None = None,
        seed: int | None = None,
    ) -> None:
        self.forward_addr = forward
        self._fwd = _Direction(FaultInjector(forward_faults or FaultSpec(), seed))
        self._rev = _Direction(
            FaultInjector(reverse_faults or FaultSpec(), None if seed is None else seed + 1)
        )
        self._peer: Address | None = None  # the vehicle's address (last datagram on L)
        self._lock = threading.Lock()
        self._heap: list[_Pending] = []
        self._order = 0
        self._stop = threading.Event()
        self._listen = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._out = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            self._listen.bind(listen)
            self._out.bind((listen[0], 0))
        except OSError as exc:
            self._listen.close()
            self._out.close()
            raise OSError(f"relay cannot bind UDP {listen[0]}:{listen[1]}: {exc}") from exc
        for s in (self._listen, self._out):
            s.setblocking(False)
        self.listen_addr: Address = self._listen.getsockname()
        self._thread = threading.Thread(target=self._run, name="udp-relay", daemon=True)

    def start(self) -> UdpRelay:
        self._thread.start()
        return self

    def close(self) -> None:
        """Stop the thread and close the sockets (pending delayed datagrams are discarded)."""
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(2.0)
        self._listen.close()
        self._out.close()

    def __enter__(self) -> UdpRelay:
        return self.start()

    def __exit__(self, *_: object) -> None:
        self.close()

    def counters(self) -> dict[str, dict[str, int]]:
        """{"forward": {...}, "reverse": {...}}: vehicle -> agent and agent -> vehicle."""
        with self._lock:
            return {"forward": self._fwd.counters(), "reverse": self._rev.counters()}

    # --- the thread ---------------------------------------------------------------------------

    def _run(self) -> None:
        socks = [self._listen, self._out]
        while not self._stop.is_set():
            with self._lock:
                next_due = self._heap[0].due_s if self._heap else None
            timeout = 0.1 if next_due is None else min(0.1, max(0.0, next_due - time.monotonic()))
            try:
                ready, _, _ = select.select(socks, [], [], timeout)
            except (OSError, ValueError):
                return
            for s in ready:
                self._drain(s, reverse=s is self._out)
            self._send_due()

    def _drain(self, sock: socket.socket, reverse: bool) -> None:
        while True:
            try:
                data, addr = sock.recvfrom(65535)
            except (BlockingIOError, InterruptedError):
                return
            except OSError:  # ICMP port unreachable of an earlier send, or closed
                if sock.fileno() < 0:
                    return
                continue
            now = time.monotonic()
            with self._lock:
                d = self._rev if reverse else self._fwd
                if not reverse:
                    self._peer = addr
                d.rx += 1
                for copy in d.injector.decide(len(data)):
                    self._order += 1
                    item = _Pending(now + copy.delay_s, self._order, copy.apply(data), reverse)
                    heapq.heappush(self._heap, item)

    def _send_due(self) -> None:
        now = time.monotonic()
        while True:
            with self._lock:
                if not self._heap or self._heap[0].due_s > now:
                    return
                item = heapq.heappop(self._heap)
                d = self._rev if item.reverse else self._fwd
                dest = self._peer if item.reverse else self.forward_addr
            sock = self._listen if item.reverse else self._out
            ok = False
            if dest is not None:
                try:
                    sock.sendto(item.data, dest)
                    ok = True
                except OSError:  # nobody listening (ICMP) or buffer full: a lost datagram
                    pass
            with self._lock:
                if ok:
                    d.tx += 1
                else:
                    d.tx_errors += 1


def parse_address(text: str, default_host: str = "127.0.0.1") -> Address:
    """ "HOST:PORT" or "PORT" -> (host, port); ValueError naming the text."""
    host, _, port = text.rpartition(":")
    try:
        p = int(port)
    except ValueError:
        raise ValueError(f"address must be HOST:PORT or PORT, got {text!r}") from None
    if not 0 <= p <= 65535:
        raise ValueError(f"port must be in 0..65535, got {text!r}")
    return (host or default_host, p)


def add_fault_arguments(p: argparse.ArgumentParser, prefix: str = "") -> None:
    """``--{prefix}loss --{prefix}delay-ms ...`` (FaultSpec fields) on a parser."""
    for name, unit in (
        ("loss", "probability"),
        ("delay-ms", "ms"),
        ("jitter-ms", "ms, uniform in [0, J]"),
        ("duplicate", "probability"),
        ("reorder", "probability"),
        ("corrupt", "probability, one byte flipped"),
    ):
        p.add_argument(f"--{prefix}{name}", type=float, default=0.0, help=f"{unit} (default 0)")


def fault_spec_from_args(args: argparse.Namespace, prefix: str = "") -> FaultSpec:
    """The FaultSpec of ``add_fault_arguments(prefix)``; ValueError names the flag."""
    attr = prefix.replace("-", "_")
    values = {
        f: getattr(args, attr + f)
        for f in ("loss", "delay_ms", "jitter_ms", "duplicate", "reorder", "corrupt")
    }
    try:
        return FaultSpec(**values)
    except ValueError as exc:
        raise ValueError(f"--{prefix}...: {exc}") from exc


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m mavformation.launch.udp_relay", description=__doc__)
    p.add_argument("--listen", required=True, help="HOST:PORT or PORT the vehicle sends to")
    p.add_argument("--forward", required=True, help="HOST:PORT of the agent")
    add_fault_arguments(p)
    p.add_argument("--one-way", action="store_true",
                   help="faults on vehicle -> agent only (default: both directions)")  # fmt: skip
    p.add_argument("--seed", type=int, default=None)
    p.add_argument("--duration", type=float, default=None, help="stop after this many seconds")
    args = p.parse_args(argv)
    try:
        spec = fault_spec_from_args(args)
        listen, forward = parse_address(args.listen), parse_address(args.forward)
    except ValueError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    signal.signal(signal.SIGINT, lambda *_: stop.set())
    try:
        relay = UdpRelay(listen, forward, spec, None if args.one_way else spec, args.seed)
    except OSError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 1
    with relay:
        (host, port), (fhost, fport) = relay.listen_addr, relay.forward_addr
        emit_ready("relay", listen=f"{host}:{port}", forward=f"{fhost}:{fport}")
        stop.wait(args.duration)
    print(json.dumps({"relay": relay.counters()}), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
