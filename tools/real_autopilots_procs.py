"""Start and stop real autopilots (PX4 SITL with SIH, ArduCopter SITL) for tools/real_autopilots.py
and tests/real_autopilots/. Nothing here builds them: the binaries come from
``MAVFORMATION_PX4_BIN`` / ``MAVFORMATION_ARDUCOPTER_BIN`` (see /work/shared/SITL.md).

Both bind 0.0.0.0: everything runs inside a private network namespace (``ensure_netns`` re-runs
the calling script under ``unshare -n`` with only loopback up). Every process is started in its
own session and stopped by process group (SIGTERM, 5 s, SIGKILL) in ``Autopilots.stop_all``.

Ports: PX4 instance i streams its API link to UDP 14540+i, the GCS link to 14550 and SIH's ground
truth (HIL_STATE_QUATERNION) to 19410+i. ArduCopter instance i gets ``--serial0
udpclient:127.0.0.1:14540+i`` (the agent) and ``--serial1 udpclient:127.0.0.1:19410+i`` (a
second link the recorder reads ATTITUDE from).
"""

from __future__ import annotations

import contextlib
import os
import signal
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

from mavformation.launch.autopilots import (
    API_PORT_BASE,
    ARDUCOPTER_ENV,
    PX4_ENV,
    TRUTH_PORT_BASE,
    arducopter_child,
    binary,
    ensure_netns,
    only_loopback,
    px4_child,
)
from mavlink_common.geo import GeoPoint

STOP_WAIT_S = 5.0
__all__ = ["API_PORT_BASE", "ARDUCOPTER_ENV", "PX4_ENV", "TRUTH_PORT_BASE", "Autopilots", "Proc",
           "binary", "ensure_netns", "only_loopback", "python_cmd"]  # fmt: skip


@dataclass
class Proc:
    name: str
    popen: subprocess.Popen[bytes]
    log: Path

    def text(self) -> str:
        return self.log.read_text(errors="replace") if self.log.exists() else ""

    def alive(self) -> bool:
        return self.popen.poll() is None


@dataclass
class Autopilots:
    """The processes of one run (autopilots and agents); ``stop_all`` always leaves none."""

    workdir: Path
    procs: list[Proc] = field(default_factory=list)

    def start(
        self, name: str, cmd: list[str], cwd: Path, env: dict[str, str] | None = None
    ) -> Proc:
        cwd.mkdir(parents=True, exist_ok=True)
        log = self.workdir / f"{name}.log"
        with log.open("wb") as fh:
            popen = subprocess.Popen(
                cmd, cwd=cwd, stdout=fh, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                env=dict(os.environ, PYTHONUNBUFFERED="1", **(env or {})), start_new_session=True,
            )  # fmt: skip
        p = Proc(name, popen, log)
        self.procs.append(p)
        return p

    def px4(self, bin_path: Path, instance: int, home: GeoPoint) -> Proc:
        """PX4 SITL, SIH quadrotor, instance ``instance`` (MAV_SYS_ID = instance + 1)."""
        c = px4_child(bin_path, instance, instance + 1, home, self.workdir / f"px4_{instance}")
        return self.start(f"px4_{instance}", list(c.cmd), c.cwd, dict(c.env))

    def arducopter(self, bin_path: Path, instance: int, sysid: int, home: GeoPoint) -> Proc:
        """ArduCopter SITL quad, instance ``instance``, serial0 to the agent, serial1 to the
        recorder; defaults from the source tree's copter.parm, fresh parameters (-w)."""
        c = arducopter_child(bin_path, instance, sysid, home,
                             self.workdir / f"arducopter_{instance}", API_PORT_BASE + instance,
                             TRUTH_PORT_BASE + instance)  # fmt: skip
        return self.start(f"arducopter_{instance}", list(c.cmd), c.cwd)

    def wait_text(self, p: Proc, text: str, timeout_s: float) -> None:
        deadline = time.monotonic() + timeout_s
        while text not in p.text():
            if not p.alive():
                raise RuntimeError(f"{p.name} exited ({p.popen.returncode}):\n{p.text()[-2000:]}")
            if time.monotonic() > deadline:
                raise RuntimeError(f"{p.name}: no '{text}' after {timeout_s:g} s")
            time.sleep(0.1)

    def stop_all(self) -> None:
        for p in reversed(self.procs):  # agents (started last) first
            if p.alive():
                with contextlib.suppress(ProcessLookupError, PermissionError):
                    os.killpg(p.popen.pid, signal.SIGTERM)
            try:
                p.popen.wait(timeout=STOP_WAIT_S)
            except subprocess.TimeoutExpired:
                with contextlib.suppress(ProcessLookupError, PermissionError):
                    os.killpg(p.popen.pid, signal.SIGKILL)
                p.popen.wait(timeout=STOP_WAIT_S)


def python_cmd(*args: str) -> list[str]:
    return [sys.executable, *args]
