"""Every run directory has a recording: the SIL swarm's is made at collect, after the flight,
from the merged telemetry (mavformation/view/replay.py: record_run), unless --no-recording.
The swarm test runs real processes on its own port block (run it inside ``unshare -n``)."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

from mavformation.cli.main import main
from mavformation.scenario.load import load_scenario
from mavformation.scenario.offline import run_scenario
from mavformation.view import paths as P
from mavformation.view.readback import read_recording
from mavformation.view.replay import record_run
from tests.support.ports import port_block

ROOT = Path(__file__).resolve().parents[2]
FIG8 = ROOT / "tools" / "scenarios" / "paper_fig8.toml"
SHORT = ("duration_s=2.0", "settle_time_s=0.5", "controller.solver=daqp")
STEPS = 101  # t = 0 .. 2 s at Ts = 20 ms


def test_record_run_makes_the_recording_from_the_telemetry(tmp_path, capsys):
    run_scenario(load_scenario(FIG8, SHORT), tmp_path, plots=False, record_timing=False)
    assert record_run(tmp_path) == tmp_path / "recording.rrd"
    assert f"recording: {tmp_path / 'recording.rrd'} (303 samples" in capsys.readouterr().out
    rec = read_recording(tmp_path / "recording.rrd")
    for vid in (1, 2, 3):
        assert rec[P.body(vid)].rows == STEPS
        assert rec[P.body(vid)].t_range_s == pytest.approx((0.0, 2.0))


def test_record_run_says_why_it_cannot_and_raises_nothing(tmp_path, capsys):
    assert record_run(tmp_path) is None
    err = capsys.readouterr().err
    assert f"recording: {tmp_path / 'recording.rrd'} not written" in err
    assert "telemetry.csv: missing" in err


def test_no_recording_reaches_the_launcher(monkeypatch, tmp_path):
    import mavformation.launch.swarm as swarm

    seen = []
    monkeypatch.setattr(swarm, "run_swarm", lambda sc, opts: seen.append(opts.recording) or 0)
    for flags, want in (((), True), (("--no-recording",), False)):
        assert main(["swarm", str(FIG8), "--out", str(tmp_path), *flags]) == 0
        assert seen[-1] is want


@pytest.mark.timeout(240)
def test_the_swarm_run_directory_has_a_recording(tmp_path):
    ports = port_block(43)
    out = tmp_path / "run"
    sets = [a for s in SHORT for a in ("--set", s)]
    cmd = [
        sys.executable, "-m", "mavformation.cli", "swarm", str(FIG8), "--lockstep", *sets,
        "--out", str(out), "--quiet", "--swarm", "view-rec",
        "--api-port-base", str(ports.api_port_base), "--api-local-base", str(ports.api_local_base),
        "--gcs-port", str(ports.gcs_port), "--gcs-local-base", str(ports.gcs_local_base),
        "--zenoh-port-base", str(ports.zenoh_port_base),
    ]  # fmt: skip
    p = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=200,
                       env=dict(os.environ, PYTHONUNBUFFERED="1"))  # fmt: skip
    assert p.returncode == 0, p.stdout + p.stderr
    assert f"recording: {out / 'recording.rrd'}" in p.stdout
    rec = read_recording(out / "recording.rrd")
    for vid in (1, 2, 3):
        assert rec[P.body(vid)].rows == STEPS
    assert rec[P.pair(1, 2, "distance")].rows == STEPS
