"""Free port blocks on 127.0.0.1, for tests and tools that start swarms side by side."""

from __future__ import annotations

import socket


def free_port_block(n: int, start: int, stop: int = 60000) -> int:
    """The first base >= start with n consecutive ports free for both UDP and TCP on loopback."""
    base = start
    while base + n <= stop:
        bad = next((p for p in range(base, base + n) if not port_free(p)), None)
        if bad is None:
            return base
        base = bad + 1
    raise RuntimeError(f"no {n} consecutive free ports in [{start}, {stop})")


def port_free(port: int, tcp: bool = True) -> bool:
    """Whether ``port`` can be bound on 127.0.0.1 for UDP (and, with ``tcp``, for TCP)."""
    for kind in (socket.SOCK_DGRAM, socket.SOCK_STREAM) if tcp else (socket.SOCK_DGRAM,):
        with socket.socket(socket.AF_INET, kind) as s:
            try:
                s.bind(("127.0.0.1", port))
            except OSError:
                return False
    return True


def free_swarm_ports(n: int, start: int) -> dict[str, int]:
    """SwarmOptions port fields for an n-vehicle swarm, each block free, from ``start`` up."""
    names = (
        "api_port_base", "api_local_base", "relay_port_base", "gcs_port", "gcs_local_base",
        "zenoh_port_base",
    )  # fmt: skip
    return {
        k: free_port_block(1 if k == "gcs_port" else n, start + 100 * i)
        for i, k in enumerate(names)
    }
