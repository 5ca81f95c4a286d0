"""A Zenoh router run from the Python wheel (no separate zenohd binary needed).

Agents in client mode connect to it; across hosts, peers connect to routers (docs/zenoh.md).
"""

from __future__ import annotations

import signal
import sys
import threading
from types import FrameType

import zenoh

from mavformation.adapters.zenoh.config import BusError, build_zenoh_config, zenoh_error_text
from mavformation.launch.readiness import emit_ready

DEFAULT_LISTEN = ("tcp/127.0.0.1:7447",)
READY_PREFIX = "zenoh router listening on "


def run_router(
    listen: list[str],
    config_file: str | None = None,
    *,
    stop: threading.Event | None = None,
) -> int:
    """Run a router listening on ``listen`` until SIGINT/SIGTERM.

    Without ``listen``, it uses the config file's listen endpoints, else tcp/127.0.0.1:7447.

    Multicast scouting is off. When ready, prints the ready line (mavformation/launch/readiness.py)
    on stdout and one ``zenoh router listening on ...`` line, for people, on stderr. Returns 0 after
    a clean shutdown, 1 if the router could not start (message on stderr). Signal handlers are
    installed only when called from the main thread; ``stop`` (optional) ends it from another
    thread.
    """
    # With a config file and no explicit endpoints, the file's listen endpoints are used.
    endpoints = list(listen) if listen or config_file else list(DEFAULT_LISTEN)
    where = ", ".join(endpoints) if endpoints else f"the endpoints of {config_file}"
    stop_event = stop if stop is not None else threading.Event()
    try:
        cfg = build_zenoh_config("router", endpoints, [], config_file)
        session = zenoh.open(cfg)
    except (BusError, zenoh.ZError) as exc:
        print(f"zenoh router could not start on {where}: {zenoh_error_text(exc)}", file=sys.stderr)
        return 1

    previous: dict[int, object] = {}

    def _on_signal(signum: int, _frame: FrameType | None) -> None:
        stop_event.set()

    if threading.current_thread() is threading.main_thread():
        for sig in (signal.SIGINT, signal.SIGTERM):
            previous[sig] = signal.signal(sig, _on_signal)
    try:
        emit_ready("router", listen=endpoints)
        print(f"{READY_PREFIX}{where}", file=sys.stderr, flush=True)
        while not stop_event.wait(0.2):  # short waits: signal handlers run between them
            pass
    finally:
        for signum, handler in previous.items():
            signal.signal(signum, handler)  # type: ignore[arg-type]
        session.close()  # type: ignore[no-untyped-call]  # stub has no annotation
    print("zenoh router stopped", file=sys.stderr, flush=True)
    return 0
