"""The view's writer process: the ring's slots (mavformation/view/handoff.py) -> samples -> a
SwarmRecorder on a recording stream (an ``.rrd`` file and/or a viewer).

    python -m mavformation.view.writer MEM_FD WAKE_FD DONE_FD     (a WriterJob pickled on stdin)

It wakes every ``POLL_S`` (its own clock: the control loop's bytes wake nobody), copies the
slots out and acknowledges them before any rerun work, so the ring is free again at once. It
sends to the sinks every ``period_s`` (wall) or ``flush_every`` samples; at the end of input (the
control loop closed its end, or exited) it sends the rest and exits. The file and the viewer get
one stream each, the viewer's opened and driven by a thread: a viewer that is not there (its
gRPC sink blocks seconds at a time) never holds the file. Ctrl-C in a terminal reaches the whole
process group: the writer ignores it and ends with its input, so the recording of an
interrupted run is complete up to its last step.
"""

from __future__ import annotations

import mmap
import os
import pickle
import queue
import signal
import sys
import threading
import time
from collections.abc import Callable

import numpy as np
from numpy.typing import NDArray

from mavformation.core.params import MpcConfig
from mavformation.core.thrust import attitude_from_input
from mavformation.view import handoff as H
from mavformation.view.samples import VehicleSample, attitude_from_ned

F64 = NDArray[np.float64]
NICE = 10  # the writer's niceness increment
VIEWER_FLUSH_S = 3.0  # at the end, how long a viewer may take to take the rest


def from_block(b: F64, layout: H.Layout, mpc: MpcConfig) -> VehicleSample:
    """A packed block as the sample ``samples.from_report`` makes of the same step."""
    u = b[H.U : H.U + 3]
    att = attitude_from_input(u, mpc.mass_kg, mpc.g_m_s2, mpc.heading_enu_rad)
    kind = b[H.Q_KIND]
    q = b[H.Q : H.Q + 4].copy()
    q_enu = None if kind == H.Q_NONE else (attitude_from_ned(q) if kind == H.Q_NED_FRD else q)
    has_b = b[H.HAS_BOUNDS] != 0.0
    start = H.FIXED + layout.max_ids
    plan = b[start : start + 3 * layout.horizon_n].reshape(layout.horizon_n, 3)
    n_con = int(b[H.N_CON])
    return VehicleSample(
        vehicle_id=int(b[H.VID]),
        t_s=float(b[H.T]),
        pos_enu_m=b[H.POS : H.POS + 3].copy(),
        ref_enu_m=b[H.REF : H.REF + 3].copy(),
        thrust_n=float(b[H.THRUST]),
        tilt_cmd_deg=float(b[H.TILT]),
        q_cmd_enu_flu=np.asarray(att.q_enu_flu, dtype=np.float64),
        q_enu_flu=q_enu,
        plan_enu_m=plan.copy() if b[H.HAS_PLAN] != 0.0 else None,
        safe_lo_enu_m=b[H.LO : H.LO + 3].copy() if has_b else None,
        safe_hi_enu_m=b[H.HI : H.HI + 3].copy() if has_b else None,
        constrained_by=tuple(int(j) for j in b[H.FIXED : H.FIXED + n_con]),
    )


def add_row(recorder: object, row: F64, layout: H.Layout, mpc: MpcConfig) -> int:
    """One slot into the recorder: a whole offline step, or one agent's step with the
    neighbours it held. The number of samples."""
    from mavformation.view.recorder import SwarmRecorder

    assert isinstance(recorder, SwarmRecorder)
    n = int(row[H.N_BLOCKS])
    samples = [from_block(layout.block(row, i), layout, mpc) for i in range(n)]
    if layout.others == 0:
        recorder.add_step(samples)
    else:
        rows = layout.others_rows(row)[: int(row[H.N_OTHERS])]
        recorder.add(samples[0], {int(r[0]): r[1:].copy() for r in rows})
    return n


def run(mem_fd: int, wake_fd: int, done_fd: int, job: H.WriterJob) -> None:
    from mavformation.view.recorder import SwarmRecorder
    from mavformation.view.viewer import open_stream

    lay = job.layout
    mm = mmap.mmap(mem_fd, job.slots * 8 * lay.slot_len)
    os.close(mem_fd)
    ring = np.frombuffer(mm, dtype=np.float64).reshape(job.slots, lay.slot_len)
    # One stream per sink, the viewer's driven from its own thread: its gRPC calls block for
    # seconds while it connects (or when it is gone), and must never hold the file's.
    to_file = None if job.rrd_path is None else open_stream(job.recording_id, job.rrd_path)
    url = job.connect_url
    to_viewer = (None if url is None
                 else Behind(lambda: open_stream(job.recording_id, None, url)))  # fmt: skip
    rec = Tee(tuple(s for s in (to_file, to_viewer) if s is not None))
    recorder = SwarmRecorder(rec, job.scenario, flush_every=job.flush_every)  # type: ignore[arg-type]
    recorder.log_static()
    sys.stdout.write("ready\n")
    sys.stdout.flush()
    os.dup2(2, 1)  # nothing else goes to the pipe nobody reads after this line
    mpc = job.scenario.controller
    read = pending = 0
    sent_at = time.monotonic()
    os.set_blocking(wake_fd, False)
    while True:
        time.sleep(H.POLL_S)  # its own clock: the control loop's byte wakes nobody
        try:
            got = os.read(wake_fd, H.MAX_SLOTS)
        except BlockingIOError:
            got = None
        if got == b"":
            break  # end of input
        if got:
            n = sum(got)  # each byte: how many slots were written since the last one
            rows = [ring[(read + k) % job.slots].copy() for k in range(n)]
            read += n
            os.write(done_fd, got)  # the same counts back: the slots are free again
            for row in rows:
                pending += add_row(recorder, row, lay, mpc)
        if pending and time.monotonic() - sent_at >= job.period_s:
            recorder.flush()
            pending, sent_at = 0, time.monotonic()
    del ring
    mm.close()
    recorder.flush()
    if to_file is not None:
        to_file.flush(timeout_sec=60.0)  # type: ignore[attr-defined]
        to_file.disconnect()  # type: ignore[attr-defined]  # the file's footer
    if to_viewer is not None:
        to_viewer.finish(VIEWER_FLUSH_S)


class Tee:
    """The recorder's calls to every stream."""

    def __init__(self, streams: tuple[object, ...]) -> None:
        self.streams = streams

    def __getattr__(self, name: str) -> object:
        def call(*args: object, **kwargs: object) -> None:
            for s in self.streams:
                getattr(s, name)(*args, **kwargs)

        return call


class Behind:
    """A stream that a thread opens (a gRPC sink's takes seconds when the viewer is not there)
    and whose calls it makes, in order; a bounded queue between (calls dropped when it is full,
    counted in ``dropped``)."""

    def __init__(self, open_stream: Callable[[], object], size: int = 2000) -> None:
        self._open = open_stream
        self.dropped = 0
        self._q: queue.Queue[tuple[str, tuple[object, ...], dict[str, object]] | None] = (
            queue.Queue(size))  # fmt: skip
        self._thread = threading.Thread(target=self._run, name="viewer", daemon=True)
        self._thread.start()

    def __getattr__(self, name: str) -> object:
        def call(*args: object, **kwargs: object) -> None:
            try:
                self._q.put_nowait((name, args, kwargs))
            except queue.Full:
                self.dropped += 1

        return call

    def _run(self) -> None:
        try:
            stream = self._open()
        except Exception as exc:
            print(f"view: no stream to the viewer ({exc})", file=sys.stderr, flush=True)
            self._q = queue.Queue(1)  # every call from now on is dropped
            return
        while (item := self._q.get()) is not None:
            name, args, kwargs = item
            try:
                getattr(stream, name)(*args, **kwargs)
            except RuntimeError as exc:  # a viewer gone away: said, and the file is not held
                print(f"view: {exc}", file=sys.stderr, flush=True)

    def finish(self, timeout_s: float) -> None:
        """Send the rest and flush, waiting at most ``timeout_s`` (then the process exits)."""
        try:
            self._q.put_nowait(("flush", (), {"timeout_sec": timeout_s}))
            self._q.put_nowait(None)
        except queue.Full:
            pass
        self._thread.join(timeout_s)
        if self._thread.is_alive() or self.dropped:
            print(f"view: the viewer did not take everything within {timeout_s:.0f} s "
                  f"({self.dropped} calls dropped)", file=sys.stderr,
                  flush=True)  # fmt: skip


def main(argv: list[str]) -> int:
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the control loop's end decides (see above)
    mem_fd, wake_fd, done_fd = (int(a) for a in argv)
    job = pickle.loads(sys.stdin.buffer.read())
    if not isinstance(job, H.WriterJob):
        print("view: writer: stdin is not a WriterJob", file=sys.stderr)
        return 2
    # On a busy machine the control loop comes first; the ring absorbs the writer's lag.
    if job.idle:
        os.sched_setscheduler(0, os.SCHED_IDLE, os.sched_param(0))
    else:
        os.nice(NICE)
    try:
        run(mem_fd, wake_fd, done_fd, job)
    except Exception as exc:
        print(f"view: writer stopped ({type(exc).__name__}: {exc})", file=sys.stderr, flush=True)
        return 1
    return 0


if __name__ == "__main__":
    status = main(sys.argv[1:])
    sys.stdout.flush()
    sys.stderr.flush()
    # The streams are flushed (the file's closed): skip rerun's exit, which waits seconds more
    # for a viewer that is gone.
    os._exit(status)
