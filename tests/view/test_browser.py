"""The served web viewer as a person opens it: Debian's Chromium, headless (software
rasterizer), loads http://127.0.0.1:<port>/?url=..., the viewer starts with no console errors,
and the recording it then holds (taken back through its own API) has the run's entities.

Opt-in (MAVFORMATION_BROWSER=1, `make browser-test`): on 2 shared cores the viewer's Wasm takes
about a minute to start under the software rasterizer, beyond this suite's budget."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

from mavformation.scenario.load import load_scenario
from mavformation.scenario.offline import run_scenario
from mavformation.view import paths as P
from mavformation.view.browser import chromium
from mavformation.view.offline import RRD_NAME, OfflineView
from mavformation.view.viewer import port_free
from mavformation.view.web_check import check_web_viewer

ROOT = Path(__file__).resolve().parents[2]
EXE = chromium()

pytestmark = [
    pytest.mark.skipif(EXE is None, reason="no chromium on PATH (apt-get install chromium)"),
    pytest.mark.skipif(os.environ.get("MAVFORMATION_BROWSER") != "1",
                       reason="browser test is opt-in: MAVFORMATION_BROWSER=1 (make browser-test)"),
]  # fmt: skip


def _free_port() -> int:
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def test_web_viewer_loads_the_recording(tmp_path):
    sc = load_scenario(ROOT / "tools/scenarios/paper_fig11.toml",
                       ["duration_s=9.0", "controller.solver=daqp"])  # fmt: skip
    view = OfflineView(sc, tmp_path / RRD_NAME, recording_id="browser-test")
    try:
        run_scenario(sc, tmp_path, plots=False, record_timing=False, observe=view)
    finally:
        view.close()
    grpc, web = _free_port(), _free_port()
    assert port_free(grpc) and port_free(web)
    res = check_web_viewer(tmp_path / RRD_NAME, str(EXE), grpc_port=grpc, web_port=web,
                           min_entities=40, timeout_s=400.0)  # fmt: skip
    assert res.errors == [], res.console
    ents = res.entities
    for vid in (1, 2, 3):
        assert ents[P.body(vid)].rows == 451
        assert ents[P.plan(vid)].rows == 451
    assert ents[P.pair(1, 3, "distance")].t_range_s == pytest.approx((0.0, 9.0))
