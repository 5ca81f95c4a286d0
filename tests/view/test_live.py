"""The live view's guarantees: the control loop never waits on it, and a viewer that cannot
start is a clear message while the flight goes on. Socket tests bind 127.0.0.1 only."""

from __future__ import annotations

import socket
import sys
import threading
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


def test_live_view_drops_when_behind_and_records_what_it_kept(tmp_path):
    sc = load_scenario(FIG8)
    release = threading.Event()

    def slow_stream():  # the recorder is stuck (a slow viewer) until released
        release.wait(30.0)
        return V.open_stream("live-test", tmp_path / "a.rrd")

    view = LiveView(sc, 1, slow_stream, queue_size=3, period_s=0.05)
    for k in range(10):
        view(_report(k))  # returns at once even though nothing is being consumed
    assert view.dropped == 7
    release.set()
    view.close()
    assert view.failed is None
    rec = read_recording(tmp_path / "a.rrd")
    assert rec[P.body(1)].rows == 3
    assert rec[P.body(1)].t_range_s == pytest.approx((0.0, 0.04))


def test_live_view_failure_is_reported_not_raised(tmp_path):
    sc = load_scenario(FIG8)

    def broken():
        raise OSError("no viewer")

    view = LiveView(sc, 1, broken, period_s=0.05)
    view.close()
    assert view.failed == "OSError: no viewer"
    view(_report(0))  # after a failure the loop's call is a no-op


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
