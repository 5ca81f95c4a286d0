"""The live view's guarantees: the control loop never waits on it, and a viewer that cannot
start is a clear message while the flight goes on. Socket tests bind 127.0.0.1 only."""

from __future__ import annotations

import os
import signal
import socket
import sys
from pathlib import Path

import numpy as np
import pytest

from mavformation.agent.control import StepReport
from mavformation.cli.main import main
from mavformation.core.mpc import SolveStatus
from mavformation.scenario.load import load_scenario
from mavformation.view import paths as P
from mavformation.view import viewer as V
from mavformation.view.live import LiveView
from mavformation.view.readback import read_recording

ROOT = Path(__file__).resolve().parents[2]
FIG8 = ROOT / "tools" / "scenarios" / "paper_fig8.toml"
SHORT = ["--set", "duration_s=1.0", "--set", "settle_time_s=0.5", "--set", "controller.solver=daqp"]


def _report(k: int) -> StepReport:
    return StepReport(
        t_s=0.02 * k, pos_enu_m=np.array([0.0, 2.0, 2.0]), vel_enu_m_s=np.zeros(3),
        ref_enu_m=np.array([0.0, 2.0, 2.0]), u_enu_m_s2=np.zeros(3), thrust_n=9.81,
        tilt_deg=0.0, status=SolveStatus.SOLVED, iterations=1, solve_time_us=1.0,
        max_violation_m=0.0, rescued=False, fallback=False, saturated=False,
        constrained_by=(), stale=(), missing=(),
    )  # fmt: skip


def _stopped(view: LiveView) -> int:
    """Stop the view's writer process (SIGSTOP) and wait until it is stopped; its pid."""
    pid = view.feed.pid
    assert pid is not None
    os.kill(pid, signal.SIGSTOP)
    _, status = os.waitpid(pid, os.WUNTRACED)
    assert os.WIFSTOPPED(status)
    return pid


def test_live_view_drops_when_behind_and_records_what_it_kept(tmp_path):
    sc = load_scenario(FIG8)
    view = LiveView(sc, 1, rrd_path=tmp_path / "a.rrd", slots=3)
    pid = _stopped(view)  # the writer is stuck (a slow viewer, a loaded machine)
    try:
        for k in range(10):
            view(_report(k))  # returns at once even though nothing is being consumed
        assert view.dropped == 7
    finally:
        os.kill(pid, signal.SIGCONT)
    view.close()
    assert view.failed is None
    rec = read_recording(tmp_path / "a.rrd")
    assert rec[P.body(1)].rows == 3
    assert rec[P.body(1)].t_range_s == pytest.approx((0.0, 0.04))


def test_an_agents_view_logs_its_pairs_from_the_neighbours_it_holds(tmp_path):
    class Heard:  # a neighbour state as the bus holds it (only its position is read)
        def __init__(self, pos: list[float]) -> None:
            self.pos_enu_m = np.array(pos)

    heard = {2: Heard([0.0, 3.0, 2.0]), 3: Heard([0.0, 2.0, 2.5])}
    view = LiveView(load_scenario(FIG8), 1, rrd_path=tmp_path / "a.rrd",
                    neighbours=lambda: heard)  # fmt: skip
    for k in range(20):
        view(_report(k))
    view.close()
    rec = read_recording(tmp_path / "a.rrd", values=True)
    for j, d in ((2, 1.0), (3, 0.5)):  # |(0, 2, 2) - heard[j]|
        pair = rec[P.pair(1, j, "distance")]
        assert pair.rows == 20
        np.testing.assert_allclose([v[0] for v in pair.values], d)


def test_a_writer_gone_is_reported_and_the_loop_goes_on(tmp_path, capsys):
    sc = load_scenario(FIG8)
    view = LiveView(sc, 1, rrd_path=tmp_path / "a.rrd")
    pid = view.feed.pid
    assert pid is not None
    os.kill(pid, signal.SIGKILL)
    assert view.feed.proc is not None
    view.feed.proc.wait()
    for k in range(view.feed.announce_every):  # the next announcement finds its pipe broken
        view(_report(k))  # said once, not raised
    assert view.failed is not None and "writer process stopped" in view.failed
    view(_report(99))  # after a failure the loop's call is a no-op
    view.close()
    assert capsys.readouterr().err.count("the flight goes on without it") == 1


def test_a_writer_that_cannot_start_is_said_and_the_loop_goes_on(monkeypatch, tmp_path, capsys):
    monkeypatch.setattr(sys, "executable", str(tmp_path / "no-python"))
    view = LiveView(load_scenario(FIG8), 1, rrd_path=tmp_path / "a.rrd")
    assert view.failed is not None and "could not start" in view.failed
    view(_report(0))  # a no-op
    view.close()
    assert "the flight goes on without it" in capsys.readouterr().err
    assert not (tmp_path / "a.rrd").exists()


def test_a_writer_that_cannot_write_says_why(tmp_path, capfd):
    sc = load_scenario(FIG8)
    view = LiveView(sc, 1, rrd_path=tmp_path / "no" / "such" / "dir" / "a.rrd")
    for k in range(3):
        view(_report(k))
    view.close()
    assert view.failed is not None  # the writer exited non-zero, or its pipe broke first
    err = capfd.readouterr().err  # the writer's own stderr (the same terminal)
    assert "view: writer stopped" in err and "no/such/dir/a.rrd" in err


def test_a_viewer_that_is_not_there_does_not_hold_the_file(tmp_path):
    """A gRPC sink to a closed port blocks seconds while it connects; the file is complete and
    the writer ends within its bound."""
    with _listening_port() as s:
        port = s.getsockname()[1]  # closed again: nothing listens there
    view = LiveView(load_scenario(FIG8), 1, rrd_path=tmp_path / "a.rrd",
                    connect_url=V.grpc_url(port))  # fmt: skip
    for k in range(50):
        view(_report(k))
    view.close()
    assert view.failed is None
    assert read_recording(tmp_path / "a.rrd")[P.body(1)].rows == 50


def _listening_port() -> socket.socket:
    s = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    s.bind((V.HOST, 0))
    s.listen()
    return s


def test_port_in_use_is_named_with_the_flag_that_moves_it():
    with _listening_port() as s:
        port = s.getsockname()[1]
        with pytest.raises(V.ViewerError) as e:
            V.ServedViewer(grpc_port=port, web_port=0).start()
    assert f"port {port} on 127.0.0.1 is in use" in str(e.value)
    assert "--view-port" in str(e.value)


def test_viewer_missing_is_a_clear_message(monkeypatch, tmp_path):
    monkeypatch.setitem(sys.modules, "rerun_cli", None)  # import rerun_cli -> ImportError
    monkeypatch.setattr(sys, "executable", str(tmp_path / "python"))
    monkeypatch.setattr(V.shutil, "which", lambda _name: None)
    with pytest.raises(V.ViewerError, match="rerun viewer is not installed.*pip install rerun-sdk"):
        V.ServedViewer().start()


def test_no_recording_writes_no_rrd(tmp_path):
    out = tmp_path / "run"
    rc = main(["scenario", "run", str(FIG8), *SHORT, "--out", str(out), "--quiet",
               "--no-plots", "--no-recording"])  # fmt: skip
    assert rc == 0
    assert (out / "telemetry.csv").is_file()
    assert not (out / "recording.rrd").exists()


def test_view_on_a_taken_port_says_so_and_flies(tmp_path, capsys):
    out = tmp_path / "run"
    with _listening_port() as s:
        port = s.getsockname()[1]
        rc = main(["scenario", "run", str(FIG8), *SHORT, "--out", str(out), "--quiet",
                   "--no-plots", "--view", "--view-port", str(port)])  # fmt: skip
    assert rc == 0
    err = capsys.readouterr().err
    assert f"view: port {port} on 127.0.0.1 is in use" in err
    assert "flying without the live view" in err
    rec = read_recording(out / "recording.rrd")  # the recording is still written
    assert rec[P.body(1)].rows == 51


def test_served_viewer_listens_on_loopback_and_stops_whole(tmp_path):
    with _listening_port() as a, _listening_port() as b:
        grpc, web = a.getsockname()[1], b.getsockname()[1]
    viewer = V.ServedViewer(grpc, web, files=(), log_path=tmp_path / "viewer.log").start()
    try:
        assert viewer.url.startswith(f"http://127.0.0.1:{web}/?url=rerun%2Bhttp")
        assert not V.port_free(grpc) and not V.port_free(web)  # the viewer holds both
    finally:
        viewer.stop()
    assert V.port_free(grpc) and V.port_free(web)  # the binary itself exited, not a wrapper


def test_a_browser_that_cannot_start_is_a_clear_message(tmp_path):
    from mavformation.view.browser import BrowserError, Page

    with pytest.raises(BrowserError, match=r"cannot start the browser .*apt-get install chromium"):
        with Page(str(tmp_path / "chromium")):
            pass


def test_no_browser_for_the_screenshot_is_a_clear_message(monkeypatch, capsys):
    monkeypatch.syspath_prepend(str(ROOT / "tools"))
    import view_screenshot

    monkeypatch.setattr(view_screenshot, "chromium", lambda: None)
    monkeypatch.setattr(sys, "argv", ["view_screenshot.py"])
    assert view_screenshot.main() == 2
    assert "no chromium on PATH (apt-get install chromium)" in capsys.readouterr().err


def test_swarm_view_on_a_taken_port_says_so_and_the_swarm_flies_without_it(capsys):
    import argparse

    from mavformation.view.cli import swarm_view

    with _listening_port() as s:
        port = s.getsockname()[1]
        args = argparse.Namespace(view="web", view_port=port, view_web_port=0)
        agent_args, close = swarm_view(args, load_scenario(FIG8))
    close()
    assert agent_args == ()  # the agents get no --view-connect: nothing to wait for
    assert f"view: port {port} on 127.0.0.1 is in use" in capsys.readouterr().err
