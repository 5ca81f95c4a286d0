"""Free port blocks on 127.0.0.1, laid out like PX4's multi-vehicle SITL ports.

A block of 100 ports from ``base``: API (base), API-local (+10), GCS (+20), GCS-local (+30),
Zenoh (+40), relays (+50): up to 10 vehicles. Tests take their own block (``port_block(k)``:
25000 + 100 k, or a free one further up), never the PX4 defaults, so that they neither clash
with each other nor with a running ``make swarm``.
"""

from __future__ import annotations

import random
import socket
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from mavformation.launch.options import SwarmOptions


def bindable(port: int, kind: int = socket.SOCK_DGRAM, host: str = "127.0.0.1") -> bool:
    with socket.socket(socket.AF_INET, kind) as s:
        try:
            s.bind((host, port))
        except OSError:
            return False
    return True


def block_free(base: int, n: int = 100) -> bool:
    """All of base .. base + n - 1 bindable for UDP and TCP."""
    return all(bindable(p) and bindable(p, socket.SOCK_STREAM) for p in range(base, base + n))


@dataclass(frozen=True)
class PortBlock:
    base: int

    @property
    def api_port_base(self) -> int:
        return self.base

    @property
    def api_local_base(self) -> int:
        return self.base + 10

    @property
    def gcs_port(self) -> int:
        return self.base + 20

    @property
    def gcs_local_base(self) -> int:
        return self.base + 30

    @property
    def zenoh_port_base(self) -> int:
        return self.base + 40

    @property
    def relay_port_base(self) -> int:
        return self.base + 50

    def zenoh_endpoint(self, i: int, host: str = "127.0.0.1") -> str:
        return f"tcp/{host}:{self.zenoh_port_base + i}"

    def swarm_options(self, out_dir: Path, swarm: str, **kw: Any) -> SwarmOptions:
        """The launcher's options on this block; without the report's PNG plots unless asked
        (``plots=True``): no test here looks at them (the launcher's are checked once,
        tests/integration/test_swarm_lockstep.py), and they cost ~1.3 s of CPU a run."""
        return SwarmOptions(
            out_dir=out_dir,
            swarm_name=swarm,
            api_port_base=self.api_port_base,
            api_local_base=self.api_local_base,
            gcs_port=self.gcs_port,
            gcs_local_base=self.gcs_local_base,
            zenoh_port_base=self.zenoh_port_base,
            **({"relay_port_base": self.relay_port_base, "plots": False} | kw),
        )

    def vehicle_args(self) -> list[str]:
        """sim-vehicles' port flags."""
        return [
            "--api-port-base", str(self.api_port_base),
            "--api-local-base", str(self.api_local_base),
            "--gcs-port", str(self.gcs_port),
            "--gcs-local-base", str(self.gcs_local_base),
        ]  # fmt: skip

    cli_args = vehicle_args


def port_block(k: int) -> PortBlock:
    """Test k's ports: 25000 + 100 k .. +99 if all are free (UDP and TCP), else a free block
    further up (25000 + 100 k + 2000 j)."""
    for j in range(10):
        base = 25000 + 100 * k + 2000 * j
        if block_free(base):
            return PortBlock(base)
    raise RuntimeError(f"no free block of 100 ports for test {k}")


def random_block(lo: int = 30000, hi: int = 60000) -> PortBlock:
    """A free block at a random base in [lo, hi) (tests that need no fixed place)."""
    for _ in range(200):
        base = random.randrange(lo, hi - 100, 100)
        if block_free(base):
            return PortBlock(base)
    raise RuntimeError(f"no free block of 100 ports in {lo}..{hi}")
