"""The served web viewer, checked as a person would use it: headless Chromium opens the page,
the viewer starts without console errors, the recording it holds (through its own API) has the
expected entities, and (optionally) a screenshot. tests/view/test_browser.py and
tools/view_screenshot.py run this.
"""

from __future__ import annotations

import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

from mavformation.view.browser import BrowserError, Page
from mavformation.view.readback import EntityContent, read_recording
from mavformation.view.viewer import ServedViewer

# Messages of the viewer's own that are not faults of the page: the software rasterizer's
# performance notice and the fonts it cannot fetch without a network.
BENIGN = (
    "fonts.googleapis.com", "fonts.gstatic.com", "software rasterizer", "swiftshader",
    "ERR_NAME_NOT_RESOLVED", "ERR_INTERNET_DISCONNECTED", "Automatic fallback to software WebGL",
)  # fmt: skip


@dataclass
class WebCheck:
    started_s: float  # page opened -> the viewer's start() resolved
    loaded_s: float  # page opened -> the viewer holds the recording
    entities: dict[str, EntityContent]
    errors: list[str]  # console errors and exceptions (benign ones left out)
    console: list[str] = field(default_factory=list)
    screenshot: Path | None = None


def check_web_viewer(
    rrd: Path,
    exe: str,
    *,
    grpc_port: int = 9876,
    web_port: int = 9090,
    timeout_s: float = 300.0,
    min_entities: int = 1,
    screenshot: Path | None = None,
    settle_s: float = 0.0,
    size: tuple[int, int] = (1280, 720),
    shoot_on_timeout: bool = False,
) -> WebCheck:
    with ServedViewer(grpc_port, web_port, files=(rrd,)) as viewer:
        with Page(exe, width=size[0], height=size[1]) as page:
            t0 = time.monotonic()
            page.open(viewer.url + "&hide_welcome_screen")
            page.wait_for("window.__mf_started || window.__mf_start_error", timeout_s)
            err = page.evaluate("window.__mf_start_error || null")
            if err:
                raise BrowserError(f"the viewer did not start: {err}")
            started = time.monotonic() - t0
            deadline = t0 + timeout_s
            with tempfile.TemporaryDirectory() as tmp:
                got = Path(tmp) / "viewer.rrd"
                while True:  # the viewer's recording grows as the proxy streams the file in
                    try:
                        got.write_bytes(page.viewer_recording(timeout_s=120.0))
                        ents = read_recording(got)
                    except Exception:  # no active recording yet: save_recording throws, or
                        ents = {}  # gives an empty store that does not decode
                    if sum(1 for e in ents.values() if e.rows) >= min_entities:
                        break
                    if time.monotonic() > deadline:
                        if shoot_on_timeout and screenshot is not None:
                            page.screenshot(screenshot)
                        raise BrowserError(
                            f"the viewer holds {sum(1 for e in ents.values() if e.rows)} "
                            f"entities with data after {timeout_s:.0f} s"
                        )
                    time.sleep(1.0)  # no event for it: the viewer's store is polled
            loaded = time.monotonic() - t0
            if screenshot is not None:
                if settle_s > 0:
                    time.sleep(settle_s)  # frames drawn by the software rasterizer
                page.screenshot(screenshot)
            errors = [e for e in page.errors if not any(b in e for b in BENIGN)]
            return WebCheck(started, loaded, ents, errors, list(page.console), screenshot)
