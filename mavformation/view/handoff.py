"""The control loop's hand-off to the view: a step copied into shared memory; a writer process
(mavformation/view/writer.py) turns it into rerun columns.

Building a step's samples and rerun's arrow columns is Python work that holds the GIL, so a
thread would not take it off the control loop. Here the control loop packs each step into a
staging row (numpy views made once), copies the row into the next slot of a ring (a memfd both
processes map), and every ``announce_every`` steps writes one byte to a pipe. The writer wakes
on its own clock (``POLL_S``), not on the bytes, so the loop never causes a context switch.
When the ring is full (the writer is behind) the step is dropped and counted (``dropped``); an
offline run, which is not real time, may wait instead (``wait_when_full``).

Synchronisation: each byte on the ``wake`` pipe is the number of slots written since the last
one; the writer sends the same bytes back on the ``done`` pipe once it has copied those slots
out. The pipes' system calls order the shared-memory accesses between the two processes, and
neither pipe can fill: at most ``slots`` bytes are ever unread, and ``slots`` <= MAX_SLOTS is
below a pipe's smallest capacity (one page).
"""

from __future__ import annotations

import mmap
import os
import pickle
import select
import subprocess
import sys
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import NDArray

from mavformation.scenario.schema import Scenario

if TYPE_CHECKING:  # the writer process does without the agent (osqp, scipy)
    from mavformation.agent.control import StepReport

F64 = NDArray[np.float64]
MAX_SLOTS = 2048
POLL_S = 0.05  # the writer takes what the ring holds this often
RING_BYTES = 8 << 20  # the ring's size budget (a large offline swarm gets fewer slots)

# One vehicle's block (float64 offsets): the scalars, then pos, ref, u, q, lo, hi in a row (so
# that packing is a few assignments), then the constrained_by ids (max_ids) and the plan Y_N
# (3 N). Absent values: Q_KIND 0, HAS_BOUNDS 0, HAS_PLAN 0.
VID, T, THRUST, TILT, Q_KIND, HAS_BOUNDS, HAS_PLAN, N_CON = range(8)
POS, REF, U, Q, LO, HI = 8, 11, 14, 17, 21, 24
FIXED = 27
Q_NONE, Q_ENU_FLU, Q_NED_FRD = 0.0, 1.0, 2.0
N_BLOCKS, N_OTHERS = 0, 1  # a slot's header; then the blocks, then (id, x, y, z) per neighbour


@dataclass(frozen=True)
class Layout:
    """A slot's shape: ``blocks`` vehicles (offline: all; an agent: its own) and up to
    ``others`` neighbour positions (an agent's view of its neighbours; offline: none)."""

    horizon_n: int
    max_ids: int
    blocks: int
    others: int

    @property
    def block_len(self) -> int:
        return FIXED + self.max_ids + 3 * self.horizon_n

    @property
    def slot_len(self) -> int:
        return 2 + self.blocks * self.block_len + 4 * self.others

    def block(self, slot: F64, i: int) -> F64:
        return slot[2 + i * self.block_len : 2 + (i + 1) * self.block_len]

    def others_rows(self, slot: F64) -> F64:
        start = 2 + self.blocks * self.block_len
        return slot[start : start + 4 * self.others].reshape(self.others, 4)


@dataclass(frozen=True)
class WriterJob:
    """What the writer process is told (pickled on its stdin)."""

    scenario: Scenario
    layout: Layout
    slots: int
    rrd_path: Path | None
    connect_url: str | None
    recording_id: str
    period_s: float  # send to a viewer at least this often (wall time)
    flush_every: int  # ... and every this many samples
    idle: bool  # run only on a CPU nothing else wants (SCHED_IDLE; else nice +10)


class BlockView:
    """Views into one block of a slot: assignments there are the whole packing."""

    def __init__(self, b: F64, layout: Layout) -> None:
        self.head, self.q = b[:POS], b[Q : Q + 4]
        self.pos, self.ref, self.u = b[POS:REF], b[REF:U], b[U:Q]
        self.lo, self.hi = b[LO:HI], b[HI:FIXED]
        self.con = b[FIXED : FIXED + layout.max_ids]
        start = FIXED + layout.max_ids
        self.plan = b[start : start + 3 * layout.horizon_n].reshape(layout.horizon_n, 3)

    def pack(
        self, vid: int, r: StepReport, q: F64 | None, q_kind: float, plan: bool = True
    ) -> None:
        """``plan``: this step's Y_N too (the feed decimates it, ``plan_every``)."""
        lo, hi, con = r.safe_lo_enu_m, r.safe_hi_enu_m, r.constrained_by
        y = r.predicted_y_enu_m if plan else None
        has_b = lo is not None and hi is not None
        self.head[:] = (vid, r.t_s, r.thrust_n, r.tilt_deg, Q_NONE if q is None else q_kind,
                        has_b, y is not None, len(con))  # fmt: skip
        self.pos[:] = r.pos_enu_m
        self.ref[:] = r.ref_enu_m
        self.u[:] = r.u_enu_m_s2
        if q is not None:
            self.q[:] = q
        if has_b:
            assert lo is not None and hi is not None
            self.lo[:] = lo if lo.ndim == 1 else lo[0]  # (N, 3) bounds: the k+1 row
            self.hi[:] = hi if hi.ndim == 1 else hi[0]
        if y is not None:
            self.plan[:] = y
        if con:
            self.con[: len(con)] = con


class _Slot:
    """One slot of the ring and the views that fill it in place."""

    def __init__(self, row: F64, layout: Layout) -> None:
        self.row = row
        self.fields = [BlockView(layout.block(row, i), layout) for i in range(layout.blocks)]
        self.others = layout.others_rows(row)


class ViewFeed:
    """The control loop's end of the hand-off; the writer process runs behind it."""

    def __init__(
        self,
        scenario: Scenario,
        *,
        rrd_path: Path | None,
        connect_url: str | None = None,
        recording_id: str = "mavformation",
        per_agent: bool = False,
        wait_when_full: bool = False,
        slots: int | None = None,
        period_s: float = 0.2,
        flush_every: int = 1500,
        plan_every: int = 1,
        announce_every: int = 10,
    ) -> None:
        n_ids = len(scenario.vehicles)
        if plan_every < 1:
            raise ValueError(f"plan_every: must be >= 1 (steps), got {plan_every}")
        self.plan_every = plan_every
        if not 1 <= announce_every <= 255:
            raise ValueError(f"announce_every: must be in 1..255 (steps), got {announce_every}")
        self.announce_every = announce_every
        self.layout = lay = Layout(
            scenario.controller.horizon_n,
            n_ids,
            1 if per_agent else n_ids,
            max(n_ids - 1, 0) if per_agent else 0,
        )
        row_bytes = 8 * lay.slot_len
        self.slots = slots or max(16, min(MAX_SLOTS, RING_BYTES // row_bytes))
        if not 1 <= self.slots <= MAX_SLOTS:
            raise ValueError(f"slots: must be in 1..{MAX_SLOTS}, got {self.slots}")
        self.wait_when_full = wait_when_full
        self.dropped = 0  # steps not recorded because the ring was full
        self.waits = 0  # steps that waited for the writer (wait_when_full)
        self.failed: str | None = None  # why the view stopped (the flight goes on)
        self._written = self._done = 0
        self.proc: subprocess.Popen[bytes] | None = None
        self._unannounced = 0  # slots written but not yet told to the writer
        self._input_ended = False
        self._stage = _Slot(np.zeros(lay.slot_len), lay)  # packed here, copied in one go
        # A live loop drops what the writer cannot take, so the writer may yield to everything
        # else (SCHED_IDLE: it never preempts the loop); an offline run waits for it, so it
        # only yields (nice +10).
        job = WriterJob(scenario, lay, self.slots, rrd_path, connect_url, recording_id,
                        period_s, flush_every, idle=not wait_when_full)  # fmt: skip
        try:
            self._start(job, self.slots * row_bytes)
        except OSError as exc:  # no process, no memfd: the flight goes on without the view
            self._fail(f"the view's writer could not start ({exc})")

    def _start(self, job: WriterJob, size: int) -> None:
        mem_fd = os.memfd_create("mavformation-view", 0)
        wake_r, self._wake_w = os.pipe()
        self._done_r, done_w = os.pipe()
        try:
            os.ftruncate(mem_fd, size)
            self._mm = mmap.mmap(mem_fd, size)
            self._ring = np.frombuffer(self._mm, dtype=np.float64).reshape(self.slots, -1)
            self._ring.fill(0.0)  # touch every page now, not in the control loop
            os.set_blocking(self._wake_w, False)
            os.set_blocking(self._done_r, False)
            self.proc = subprocess.Popen(
                [sys.executable, "-m", "mavformation.view.writer",
                 str(mem_fd), str(wake_r), str(done_w)],
                stdin=subprocess.PIPE, stdout=subprocess.PIPE, pass_fds=(mem_fd, wake_r, done_w),
                env=_child_env(),
            )  # fmt: skip
            assert self.proc.stdin is not None
            self.proc.stdin.write(pickle.dumps(job))
            self.proc.stdin.close()
        except BaseException:
            os.close(self._wake_w)
            os.close(self._done_r)
            raise
        finally:
            for fd in (mem_fd, wake_r, done_w):
                os.close(fd)

    # --- the control loop's calls: copies, a write now and then, never a wait unless asked --

    def put_step(self, reports: Mapping[int, StepReport], q_ned_frd: Mapping[int, F64]) -> None:
        """Every vehicle's step (offline), with its airframe's attitude."""
        slot = self._next()
        if slot is None:
            return
        plan = self._written % self.plan_every == 0
        for f, (vid, r) in zip(slot.fields, reports.items(), strict=False):
            f.pack(vid, r, q_ned_frd.get(vid), Q_NED_FRD, plan)
        slot.row[N_BLOCKS] = min(len(reports), self.layout.blocks)
        self._send()

    def put(self, vid: int, r: StepReport, q_enu_flu: F64 | None,
            others_enu_m: Mapping[int, F64]) -> None:  # fmt: skip
        """One agent's step, with its vehicle's attitude and the neighbour positions it holds."""
        slot = self._next()
        if slot is None:
            return
        slot.fields[0].pack(vid, r, q_enu_flu, Q_ENU_FLU, self._written % self.plan_every == 0)
        slot.row[N_BLOCKS] = 1.0
        rows = slot.others
        m = 0
        for j, p in others_enu_m.items():
            if m == len(rows):
                break
            rows[m, 0] = j
            rows[m, 1:] = p
            m += 1
        slot.row[N_OTHERS] = m
        self._send()

    def _next(self) -> _Slot | None:
        """The staging slot to fill, or None: the view has failed, or the ring is full."""
        if self.failed is not None or self.proc is None:
            return None
        if self._written - self._done >= self.slots and not self._room():
            self.dropped += 1
            return None
        return self._stage

    def _send(self) -> None:
        """The staged step into the ring; the writer is told every ``announce_every``."""
        self._ring[self._written % self.slots] = self._stage.row
        self._written += 1
        self._unannounced += 1
        if self._unannounced >= self.announce_every:
            self._announce()

    def _announce(self) -> None:
        """One byte on the wake pipe: how many slots were written since the last one."""
        n, self._unannounced = self._unannounced, 0
        try:
            os.write(self._wake_w, bytes((n,)))
        except OSError as exc:  # the writer is gone: the flight goes on without the view
            self._fail(f"the view's writer process stopped ({exc})")

    def _room(self) -> bool:
        """Catch up with the writer's progress; wait for it only when asked to."""
        if self._unannounced:
            self._announce()  # the writer cannot free what it has not been told of
        while self.failed is None:
            try:
                self._done += sum(os.read(self._done_r, MAX_SLOTS))
            except BlockingIOError:
                pass
            if self._written - self._done < self.slots:
                return True
            if not self.wait_when_full or self.proc is None or self.proc.poll() is not None:
                return False
            self.waits += 1
            select.select([self._done_r], [], [], 1.0)
        return False

    def wait_ready(self, timeout_s: float = 30.0) -> bool:
        """Wait until the writer has its stream open (it says so on its stdout); a flight
        need not wait (the ring holds the first steps), a benchmark does, for a quiet start."""
        if self.proc is None or self.proc.stdout is None:
            return False
        ready, _, _ = select.select([self.proc.stdout], [], [], timeout_s)
        return bool(ready) and self.proc.stdout.readline() == b"ready\n"

    def _fail(self, why: str) -> None:
        self.failed = why
        print(f"view: {why}; the flight goes on without it", file=sys.stderr, flush=True)

    # --- the end -----------------------------------------------------------------------

    def end_input(self) -> None:
        """No more steps: the writer sends the rest and exits (``close`` waits for it)."""
        if self.proc is None or self._input_ended:
            return
        if self._unannounced and self.failed is None:
            self._announce()
        self._input_ended = True
        os.close(self._wake_w)  # end of input

    def close(self, timeout_s: float = 60.0) -> int | None:
        """Let the writer finish (bounded); its exit status (None: it was stopped)."""
        self.end_input()
        proc, self.proc = self.proc, None
        if proc is None:
            return None
        try:
            rc: int | None = proc.wait(timeout_s)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
            rc = None
            self._fail(f"the view's writer did not finish within {timeout_s:.0f} s")
        os.close(self._done_r)
        if proc.stdout is not None:
            proc.stdout.close()
        del self._ring
        try:
            self._mm.close()
        except BufferError:  # a view into it still held somewhere: the collector frees it
            pass
        if rc not in (0, None) and self.failed is None:
            self.failed = f"the view's writer exited with status {rc}"
        return rc

    @property
    def pid(self) -> int | None:
        return None if self.proc is None else self.proc.pid


def _child_env() -> dict[str, str]:
    """The writer imports this package from where this process found it."""
    root = str(Path(__file__).resolve().parents[2])
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join(p for p in (root, env.get("PYTHONPATH")) if p)
    return env
