"""Where a recording goes: an ``.rrd`` file, rerun's web viewer served on 127.0.0.1, or a native
viewer. The viewer is a separate process (the ``rerun`` binary of the rerun-sdk package), so a
flight never waits on it: a recording stream buffers and drops, the control loop never blocks.
"""

from __future__ import annotations

import shutil
import socket
import subprocess
import sys
import time
import urllib.parse
from dataclasses import dataclass, field
from pathlib import Path

HOST = "127.0.0.1"
GRPC_PORT = 9876  # rerun's default gRPC (SDK -> viewer) port
WEB_PORT = 9090  # rerun's default web viewer port
APP_ID = "mavformation"


class ViewerError(Exception):
    """A viewer that cannot be started; the message says why and what to do."""


def rerun_binary() -> Path:
    """The ``rerun`` executable installed with rerun-sdk: the binary itself (``rerun_cli/rerun``;
    the ``rerun`` script beside Python is a wrapper that a terminate would orphan it from),
    else ``rerun`` beside this Python or on PATH."""
    try:
        import rerun_cli

        binary = Path(rerun_cli.__file__).parent / "rerun"
        if binary.is_file():
            return binary
    except ImportError:
        pass
    here = Path(sys.executable).parent / "rerun"
    if here.is_file():
        return here
    found = shutil.which("rerun")
    if found is None:
        raise ViewerError(
            "the rerun viewer is not installed (no `rerun` beside "
            f"{sys.executable} or on PATH): pip install rerun-sdk"
        )
    return Path(found)


def port_free(port: int, host: str = HOST) -> bool:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        try:
            s.bind((host, port))
        except OSError:
            return False
    return True


def check_ports(grpc_port: int, web_port: int | None) -> None:
    """ViewerError naming the port (and the flag that moves it) if one is taken."""
    for port, flag in ((grpc_port, "--view-port"), (web_port, "--view-web-port")):
        if port is not None and not port_free(port):
            raise ViewerError(
                f"port {port} on {HOST} is in use (another rerun viewer, or another program): "
                f"stop it or choose another with {flag} PORT"
            )


def grpc_url(port: int) -> str:
    return f"rerun+http://{HOST}:{port}/proxy"


def web_url(web_port: int, grpc_port: int) -> str:
    return f"http://{HOST}:{web_port}/?url={urllib.parse.quote(grpc_url(grpc_port), safe='')}"


def _accepts(port: int) -> bool:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.settimeout(0.2)
        return s.connect_ex((HOST, port)) == 0


@dataclass
class ServedViewer:
    """``rerun --serve-web`` bound to 127.0.0.1: a gRPC proxy (recordings stream into it) and
    the web viewer's page; ``files`` (.rrd) are loaded into it. ``native``: a native viewer
    window instead (needs a display)."""

    grpc_port: int = GRPC_PORT
    web_port: int = WEB_PORT
    files: tuple[Path, ...] = ()
    native: bool = False
    start_timeout_s: float = 20.0
    log_path: Path | None = None
    proc: subprocess.Popen[bytes] | None = field(default=None, init=False)

    @property
    def grpc_url(self) -> str:
        return grpc_url(self.grpc_port)

    @property
    def url(self) -> str:
        """What a person opens: the web viewer's page connected to the gRPC proxy."""
        return self.grpc_url if self.native else web_url(self.web_port, self.grpc_port)

    def start(self) -> ServedViewer:
        exe = rerun_binary()
        check_ports(self.grpc_port, None if self.native else self.web_port)
        if self.native:
            import os

            if not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")):
                raise ViewerError(
                    "a native viewer needs a display (DISPLAY or WAYLAND_DISPLAY is unset): "
                    "use the web viewer (--view web) and open the printed URL"
                )
            args = [str(exe), "--bind", HOST, "--port", str(self.grpc_port)]
        else:
            args = [str(exe), "--serve-web", "--bind", HOST, "--port", str(self.grpc_port),
                    "--web-viewer-port", str(self.web_port)]  # fmt: skip
        args += [str(f) for f in self.files]
        out = subprocess.DEVNULL if self.log_path is None else self.log_path.open("wb")
        # Its own session: stop() ends the viewer and anything it started, by its group.
        self.proc = subprocess.Popen(args, stdout=out, stderr=subprocess.STDOUT,
                                     stdin=subprocess.DEVNULL, start_new_session=True)  # fmt: skip
        ports = [self.grpc_port] if self.native else [self.grpc_port, self.web_port]
        deadline = time.monotonic() + self.start_timeout_s
        while not all(_accepts(p) for p in ports):
            if self.proc.poll() is not None:
                raise ViewerError(f"the rerun viewer exited at start (status "
                                  f"{self.proc.returncode}): {' '.join(args)}")  # fmt: skip
            if time.monotonic() > deadline:
                self.stop()
                raise ViewerError(f"the rerun viewer did not listen on {HOST}:{ports} within "
                                  f"{self.start_timeout_s:.0f} s")  # fmt: skip
            time.sleep(0.05)  # polling a socket the child is about to open: no event to wait on
        return self

    def wait(self) -> int:
        assert self.proc is not None
        return self.proc.wait()

    def stop(self) -> None:
        p, self.proc = self.proc, None
        if p is None or p.poll() is not None:
            return
        import os
        import signal

        os.killpg(p.pid, signal.SIGTERM)
        try:
            p.wait(5.0)
        except subprocess.TimeoutExpired:
            os.killpg(p.pid, signal.SIGKILL)
            p.wait()

    def __enter__(self) -> ServedViewer:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()


def open_stream(
    recording_id: str, rrd_path: Path | None = None, connect_url: str | None = None
) -> object:
    """A RecordingStream into ``rrd_path`` and/or a viewer's gRPC proxy (``connect_url``)."""
    import rerun as rr

    rec = rr.RecordingStream(APP_ID, recording_id=recording_id)
    rr.set_log_time_enabled(False, recording=rec)  # one timeline: mission time t
    rr.set_log_tick_enabled(False, recording=rec)
    sinks: list[object] = []
    if rrd_path is not None:
        sinks.append(rr.FileSink(str(rrd_path)))
    if connect_url is not None:
        sinks.append(rr.GrpcSink(connect_url))
    if sinks:
        rec.set_sinks(*sinks)  # type: ignore[arg-type]
    return rec
