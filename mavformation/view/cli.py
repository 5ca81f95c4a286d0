"""The view's command-line parts: ``--view``/``--no-recording`` flags and ``mavformation view``.

``mavformation view RUN_DIR`` replays a run: its ``recording.rrd``, or, for runs without one
(older versions, SIL runs), a recording made from its telemetry.csv. It serves the web viewer
on 127.0.0.1 and prints the URL (``--save FILE``: write the recording only).
"""

from __future__ import annotations

import argparse
import importlib.util
import sys
import uuid
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from mavformation.scenario.schema import Scenario

EXIT_VIEW = 2


def add_view_arguments(p: argparse.ArgumentParser, *, recording: bool) -> None:
    """``--view [web|native]``, its ports, and (offline runs) ``--no-recording``."""
    p.add_argument(
        "--view", nargs="?", const="web", choices=("web", "native"), default=None,
        help="stream to a rerun viewer: its web viewer served on 127.0.0.1 (default; the URL "
        "is printed) or a native viewer window (docs/view.md)",
    )  # fmt: skip
    p.add_argument("--view-port", type=int, default=9876, help="viewer gRPC port (127.0.0.1)")
    p.add_argument("--view-web-port", type=int, default=9090, help="web viewer port (127.0.0.1)")
    if recording:
        p.add_argument(
            "--no-recording", action="store_true",
            help="do not write recording.rrd into the run directory",
        )  # fmt: skip


def say(line: str) -> None:
    print(line, file=sys.stderr, flush=True)


@dataclass
class OfflineSession:
    """The view of one offline run: ``observe`` for run_scenario, ``close`` after it."""

    observe: Callable[..., None] | None
    close: Callable[[], None]
    end_input: Callable[[], None] | None = None  # run_scenario's after_flight


def offline_session(args: argparse.Namespace, scenario: Scenario, out: Path) -> OfflineSession:
    """Recording into ``out``/recording.rrd (unless --no-recording) and/or a live viewer; a
    viewer that cannot start is said and the run goes on without it."""
    want_file = not getattr(args, "no_recording", False)
    if not want_file and args.view is None:
        return OfflineSession(None, lambda: None)
    try:
        from mavformation.view.offline import RRD_NAME, OfflineView
        from mavformation.view.viewer import ServedViewer, ViewerError
    except ImportError as exc:  # rerun-sdk missing: the flight does not depend on the view
        say(f"view: rerun-sdk is not importable ({exc}); flying without a recording")
        return OfflineSession(None, lambda: None)
    if importlib.util.find_spec("rerun") is None:  # the writer process would fail to start
        say("view: rerun-sdk is not installed (pip install rerun-sdk); flying without a recording")
        return OfflineSession(None, lambda: None)
    viewer = None
    if args.view is not None:
        try:
            viewer = ServedViewer(args.view_port, args.view_web_port,
                                  native=args.view == "native").start()  # fmt: skip
            say(f"view: {viewer.url}")
        except ViewerError as exc:
            say(f"view: {exc}; flying without the live view")
    out.mkdir(parents=True, exist_ok=True)
    view = OfflineView(
        scenario,
        out / RRD_NAME if want_file else None,
        connect_url=viewer.grpc_url if viewer is not None else None,
        recording_id=f"{scenario.name}-{uuid.uuid4().hex[:8]}",
    )

    def close() -> None:
        view.close()  # a writer that failed has said why; the flight was not affected
        if want_file and view.failed is None:
            say(f"recording: {out / RRD_NAME} (replay: mavformation view {out})")
        if viewer is not None:
            if sys.stdin.isatty():
                say(f"view: serving {viewer.url}; Ctrl-C to stop")
                try:
                    viewer.wait()
                except KeyboardInterrupt:
                    pass
            viewer.stop()

    return OfflineSession(view, close, view.end_input)


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("dir", help="a run directory (recording.rrd, or telemetry.csv + scenario.toml)")
    p.add_argument("--save", metavar="FILE", help="write the recording to FILE, serve nothing")
    p.add_argument("--from-telemetry", action="store_true",
                   help="rebuild from telemetry.csv even when recording.rrd exists")  # fmt: skip
    p.add_argument("--native", action="store_true", help="a native viewer window, not the web")
    p.add_argument("--view-port", type=int, default=9876, help="viewer gRPC port (127.0.0.1)")
    p.add_argument("--view-web-port", type=int, default=9090, help="web viewer port (127.0.0.1)")


def run_cli(args: argparse.Namespace) -> int:
    from mavformation.view.offline import RRD_NAME
    from mavformation.view.replay import ReplayError, replay_to_rrd
    from mavformation.view.viewer import ServedViewer, ViewerError

    run_dir = Path(args.dir)
    if not run_dir.is_dir():
        say(f"error: {run_dir}: not a directory")
        return EXIT_VIEW
    rrd = run_dir / RRD_NAME
    agents = sorted((run_dir / "agents").glob("agent_*.rrd"))  # a SIL run flown with --view
    files: tuple[Path, ...] = (rrd,)
    if agents and args.save is None and not args.from_telemetry:
        files = tuple(agents)  # richer than the swarm's recording.rrd (made from telemetry)
    elif args.save is not None or args.from_telemetry or not rrd.is_file():
        target = Path(args.save) if args.save is not None else run_dir / "replay.rrd"
        try:
            n = replay_to_rrd(run_dir, target)
        except ReplayError as exc:
            say(f"error: {exc}")
            return EXIT_VIEW
        say(f"recording: {target} ({n} samples from {run_dir / 'telemetry.csv'})")
        files = (target,)
        if args.save is not None:
            return 0
    try:
        viewer = ServedViewer(args.view_port, args.view_web_port, files=files,
                              native=args.native).start()  # fmt: skip
    except ViewerError as exc:
        say(f"error: {exc}")
        return EXIT_VIEW
    print(viewer.url, flush=True)
    say("view: serving; Ctrl-C to stop")
    try:
        return viewer.wait()
    except KeyboardInterrupt:
        return 0
    finally:
        viewer.stop()


def swarm_view(
    args: argparse.Namespace, scenario: Scenario
) -> tuple[tuple[str, ...], Callable[[], None]]:
    """``swarm --view``: the viewer served here; the agents' flags to stream into it."""
    if args.view is None:
        return (), lambda: None
    try:
        from mavformation.view.viewer import ServedViewer, ViewerError
    except ImportError as exc:
        say(f"view: rerun-sdk is not importable ({exc}); flying without the live view")
        return (), lambda: None
    try:
        viewer = ServedViewer(args.view_port, args.view_web_port,
                              native=args.view == "native").start()  # fmt: skip
    except ViewerError as exc:
        say(f"view: {exc}; flying without the live view")
        return (), lambda: None
    say(f"view: {viewer.url}")
    rid = f"{scenario.name}-{uuid.uuid4().hex[:8]}"

    def close() -> None:
        if sys.stdin.isatty():
            say(f"view: serving {viewer.url}; Ctrl-C to stop")
            try:
                viewer.wait()
            except KeyboardInterrupt:
                pass
        viewer.stop()

    return ("--view-connect", viewer.grpc_url, "--view-recording-id", rid), close
