"""One supervisor for every child of the swarm: start, await readiness, watch, stop in order.

Each child's stdout is read by a thread of its own: ready lines (mavformation/launch/readiness.py)
mark it ready, other JSON lines are kept by kind (an agent's status, bus counters and final report,
a relay's counters), every line also goes to the child's log, ``<out>/<name>.log``, which also takes
its stderr. ``Supervisor`` is a context manager: leaving it, by any path, stops every child still
running (in ``STOP_ORDER``), joins the readers and closes every log.
"""

from __future__ import annotations

import contextlib
import json
import os
import signal
import subprocess
import threading
import time
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Any

from mavformation.launch.plan import STOP_ORDER, ChildSpec
from mavformation.launch.readiness import parse_ready
from mavformation.launch.start import parse_mission_start

_WATCH_S = 0.1  # longest a wait goes without looking at exits and interrupts


@dataclass
class Child:
    """A started child: its process and what it has said so far (guarded by the supervisor)."""

    spec: ChildSpec
    proc: subprocess.Popen[str]
    log: IO[str]
    ready: list[dict[str, Any]] = field(default_factory=list)
    lines: list[str] = field(default_factory=list)  # non-JSON stdout lines
    status: dict[int, dict[str, Any]] = field(default_factory=dict)  # agents, by vehicle id
    done: dict[int, dict[str, Any]] = field(default_factory=dict)
    bus: dict[int, dict[str, Any]] = field(default_factory=dict)
    relay: dict[str, Any] = field(default_factory=dict)
    clock: dict[int, dict[str, Any]] = field(default_factory=dict)  # agents: the agreed t = 0
    mission_start_s: float | None = None  # sim-vehicles: t = 0 it took (launch/start.py)
    eof: bool = False  # its stdout closed (it exited, or is exiting)

    @property
    def name(self) -> str:
        return self.spec.name

    @property
    def is_ready(self) -> bool:
        if self.spec.role != "agent":
            return bool(self.ready)
        return {m.get("vehicle") for m in self.ready} >= set(self.spec.vehicle_ids)

    def running(self) -> bool:
        return self.proc.poll() is None

    def take(self, line: str) -> None:
        """Record one stdout line."""
        s = line.strip()
        if not s.startswith("{"):
            if s:
                self.lines.append(s)
                text = self.spec.ready_text
                if text is not None and text in s and not self.ready:
                    self.ready.append({"ready": self.spec.role, "line": s})
            return
        ready = parse_ready(s)
        if ready is not None:
            self.ready.append(ready)
            return
        t0 = parse_mission_start(s)
        if t0 is not None:
            self.mission_start_s = t0
            return
        try:
            msg = json.loads(s)
        except json.JSONDecodeError:
            self.lines.append(s)
            return
        if not isinstance(msg, dict):
            return
        vid = msg.get("vehicle")
        if "relay" in msg:
            self.relay = msg["relay"]
        elif not isinstance(vid, int):
            return
        elif isinstance(msg.get("clock"), dict):
            self.clock[vid] = msg["clock"]
        elif msg.get("done"):
            self.done[vid] = msg
        elif "bus" in msg:
            self.bus[vid] = msg["bus"]
        elif "t_s" in msg:
            self.status[vid] = msg


class StartFailed(RuntimeError):
    """A child that exited, or did not become ready, before its group was ready."""


class Supervisor:
    """The children of one run, all started through ``start`` and stopped by ``stop``/``close``."""

    def __init__(
        self, log_dir: Path, env: dict[str, str] | None = None, stop_timeout_s: float = 10.0
    ) -> None:
        self.log_dir = log_dir
        self.env = dict(os.environ if env is None else env, PYTHONUNBUFFERED="1")
        self.stop_timeout_s = stop_timeout_s
        self.children: list[Child] = []
        self._threads: list[threading.Thread] = []
        self._cond = threading.Condition()

    def __enter__(self) -> Supervisor:
        return self

    def __exit__(self, *_: object) -> None:
        self.close()

    # --- start ----------------------------------------------------------------------------------

    def start(self, spec: ChildSpec) -> Child:
        log = (self.log_dir / f"{spec.name}.log").open("w")
        try:
            proc = subprocess.Popen(
                list(spec.cmd),
                stdout=subprocess.PIPE,
                stderr=log,
                stdin=subprocess.PIPE if spec.takes_start else subprocess.DEVNULL,
                text=True,
                errors="replace",
                env=dict(self.env, **dict(spec.env)) if spec.env else self.env,
                cwd=spec.cwd,
                start_new_session=True,  # a Ctrl-C reaches the launcher only: it stops them
            )
        except BaseException:
            log.close()
            raise
        child = Child(spec, proc, log)
        with self._cond:
            self.children.append(child)
        t = threading.Thread(target=self._read, args=(child,), name=f"read-{spec.name}")
        t.daemon = True
        t.start()
        self._threads.append(t)
        return child

    def start_group(
        self,
        specs: Sequence[ChildSpec],
        timeout_s: float,
        interrupted: Callable[[], bool] = lambda: False,
    ) -> list[Child]:
        """Start ``specs`` together and wait until those with ``await_ready`` are ready.

        StartFailed names the first child that exited or was not ready in ``timeout_s``, or
        says that the launcher was interrupted meanwhile."""
        group = [self.start(s) for s in specs]
        self.await_ready([c for c in group if c.spec.await_ready], timeout_s, interrupted)
        return group

    def await_ready(
        self, group: Iterable[Child], timeout_s: float, interrupted: Callable[[], bool]
    ) -> None:
        pending = list(group)
        deadline = time.monotonic() + timeout_s
        with self._cond:
            while True:
                pending = [c for c in pending if not c.is_ready]
                if not pending:
                    return
                for c in pending:
                    if c.eof or not c.running():
                        with contextlib.suppress(subprocess.TimeoutExpired):
                            c.proc.wait(timeout=1.0)  # its status, once it has closed stdout
                        raise StartFailed(
                            f"{c.name} exited before it was ready (status {c.proc.poll()}; "
                            f"see {c.log.name})"
                        )
                if interrupted():
                    raise StartFailed("interrupted while starting")
                left = deadline - time.monotonic()
                if left <= 0:
                    names = ", ".join(c.name for c in pending)
                    raise StartFailed(f"{names} not ready after {timeout_s:g} s (see their logs)")
                self._cond.wait(min(left, _WATCH_S))

    def _read(self, child: Child) -> None:
        stream = child.proc.stdout
        assert stream is not None
        try:
            for line in stream:
                child.log.write(line)
                child.log.flush()
                with self._cond:
                    child.take(line)
                    self._cond.notify_all()
        except (OSError, ValueError):  # closed under us by close() after a join timed out
            pass
        with self._cond:
            child.eof = True
            self._cond.notify_all()

    # --- watch ----------------------------------------------------------------------------------

    @staticmethod
    def send(child: Child, line: str) -> None:
        """One line on the child's stdin (ChildSpec.takes_start); a child gone is left to the
        watch."""
        stream = child.proc.stdin
        if stream is None:
            raise ValueError(f"{child.name}: its stdin is not a pipe (ChildSpec.takes_start)")
        with contextlib.suppress(BrokenPipeError, ValueError):
            stream.write(line + "\n")
            stream.flush()

    def wait_for(self, predicate: Callable[[], bool], timeout_s: float) -> bool:
        """Wait until ``predicate()`` (over the children's records) holds, at most timeout_s."""
        with self._cond:
            return self._cond.wait_for(predicate, timeout_s)

    @staticmethod
    def reap(child: Child, timeout_s: float) -> None:
        """Wait up to timeout_s for a child that is ending by itself (no signal)."""
        try:
            child.proc.wait(timeout=timeout_s)
        except subprocess.TimeoutExpired:
            pass

    def snapshot(self, fn: Callable[[], Any]) -> Any:
        """``fn()`` with the readers held off (a consistent view of the children's records)."""
        with self._cond:
            return fn()

    # --- stop -----------------------------------------------------------------------------------

    def stop(self, children: Iterable[Child]) -> None:
        """SIGTERM to every one still running, wait up to stop_timeout_s, then SIGKILL."""
        group = [c for c in children if c.running()]
        for c in group:
            c.proc.send_signal(signal.SIGTERM)
        deadline = time.monotonic() + self.stop_timeout_s
        for c in group:
            try:
                c.proc.wait(timeout=max(0.1, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                c.proc.kill()
                c.proc.wait(timeout=5)

    def stop_all(self) -> None:
        """Stop every child in STOP_ORDER (agents, then vehicles, then router and relays)."""
        for roles in STOP_ORDER:
            self.stop(c for c in self.children if c.spec.role in roles)
        self.stop(self.children)  # any other role, last

    def close(self) -> None:
        """Stop all, join the readers, close the logs (idempotent)."""
        try:
            self.stop_all()
        finally:
            for t in self._threads:
                t.join(timeout=2)
            self._threads.clear()
            for c in self.children:
                for pipe in (c.proc.stdout, c.proc.stdin):
                    if pipe is not None:
                        with contextlib.suppress(OSError):
                            pipe.close()
                c.log.close()

    def of(self, *roles: str) -> list[Child]:
        return [c for c in self.children if c.spec.role in roles]
