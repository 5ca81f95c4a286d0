"""Real processes for tests: start, await the ready line (mavformation/launch/readiness.py), stop.

``Procs`` holds what one test started; its ``stop_all``, called in a ``finally``, leaves none
running: SIGTERM to each process group by tier (agents first, so they hand their vehicles
back, then vehicles and routers), a bounded wait, then SIGKILL. ``sim_vehicles`` is a real
``sim-vehicles`` process as a context manager.
"""

from __future__ import annotations

import contextlib
import os
import signal
import subprocess
import sys
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from mavformation.launch.readiness import parse_ready

REPO = Path(__file__).resolve().parents[2]
PY = sys.executable
STOP_WAIT_S = 5.0


def wait_until(pred: Callable[[], Any], timeout_s: float, what: str, poll_s: float = 0.02) -> Any:
    """Poll ``pred`` until it returns a true value (returned); AssertionError after timeout_s."""
    deadline = time.monotonic() + timeout_s
    while True:
        v = pred()
        if v:
            return v
        if time.monotonic() >= deadline:
            raise AssertionError(f"timed out after {timeout_s} s waiting for {what}")
        time.sleep(poll_s)


def ready_lines(text: str) -> list[dict[str, Any]]:
    """The ready messages in a process's output."""
    return [m for m in map(parse_ready, text.splitlines()) if m is not None]


@dataclass
class Proc:
    name: str
    popen: subprocess.Popen[bytes]
    log: Path
    tier: int  # stop order: 0 first (agents), then 1 (vehicles, routers)
    started_s: float

    @property
    def pid(self) -> int:
        return self.popen.pid

    def alive(self) -> bool:
        return self.popen.poll() is None

    def text(self) -> str:
        return self.log.read_text(errors="replace") if self.log.exists() else ""


class Procs:
    """The processes one test started; ``stop_all`` always leaves none running."""

    def __init__(self) -> None:
        self.procs: list[Proc] = []

    def start(
        self,
        name: str,
        cmd: list[str],
        log: Path,
        *,
        tier: int = 0,
        env: dict[str, str] | None = None,
    ) -> Proc:
        log.parent.mkdir(parents=True, exist_ok=True)
        with log.open("wb") as fh:
            popen = subprocess.Popen(
                cmd,
                stdout=fh,
                stderr=subprocess.STDOUT,
                stdin=subprocess.DEVNULL,
                cwd=REPO,
                env=dict(os.environ, PYTHONUNBUFFERED="1", **(env or {})),
                start_new_session=True,
            )
        p = Proc(name, popen, log, tier, time.monotonic())
        self.procs.append(p)
        return p

    def stop_all(self) -> None:
        for tier in sorted({p.tier for p in self.procs}):
            group = [p for p in self.procs if p.tier == tier and p.alive()]
            for p in group:
                with contextlib.suppress(ProcessLookupError, PermissionError):
                    os.killpg(p.pid, signal.SIGTERM)
            deadline = time.monotonic() + STOP_WAIT_S
            for p in group:
                try:
                    p.popen.wait(timeout=max(0.1, deadline - time.monotonic()))
                except subprocess.TimeoutExpired:
                    with contextlib.suppress(ProcessLookupError, PermissionError):
                        os.killpg(p.pid, signal.SIGKILL)
                    p.popen.wait(timeout=STOP_WAIT_S)


def wait_ready(p: Proc, timeout_s: float = 20.0, count: int = 1) -> float:
    """Wait for ``count`` ready lines in ``p``'s log; returns when they were seen (monotonic).
    AssertionError with the log if it exits first."""

    def ready() -> bool:
        if not p.alive():
            raise AssertionError(f"{p.name} exited with {p.popen.returncode}:\n{p.text()}")
        return len(ready_lines(p.text())) >= count

    wait_until(ready, timeout_s, f"{p.name} ready", poll_s=0.01)
    return time.monotonic()


def read_ready(proc: subprocess.Popen[str], timeout_s: float) -> dict[str, Any]:
    """Read ``proc``'s stdout (a text pipe) up to its ready line, leaving the rest to the
    caller; RuntimeError (with its stderr, when piped) if it ends first, or is not ready after
    timeout_s (checked between lines: a silent hang is pytest-timeout's)."""
    assert proc.stdout is not None
    deadline = time.monotonic() + timeout_s
    while True:
        line = proc.stdout.readline()
        msg = parse_ready(line)
        if msg is not None:
            return msg
        if not line or time.monotonic() > deadline:
            proc.poll()
            err = proc.stderr.read() if proc.stderr is not None and not line else ""
            raise RuntimeError(f"{proc.args!r} not ready (exit {proc.returncode}): {err}")


def stop(proc: subprocess.Popen[Any]) -> None:
    """SIGTERM, a bounded wait, SIGKILL; its pipes closed."""
    if proc.poll() is None:
        proc.terminate()
        try:
            proc.wait(timeout=STOP_WAIT_S)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(timeout=STOP_WAIT_S)
    for f in (proc.stdout, proc.stderr):
        if f is not None:
            f.close()


@contextlib.contextmanager
def sim_vehicles(*args: str, ready_timeout_s: float = 30.0) -> Iterator[subprocess.Popen[str]]:
    """A real ``sim-vehicles`` process, its ready line read from stdout; stopped on exit."""
    proc = subprocess.Popen(
        [PY, "-m", "sim_vehicles.cli", *args],
        cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    try:
        read_ready(proc, ready_timeout_s)
        yield proc
    finally:
        stop(proc)
