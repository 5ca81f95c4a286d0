"""Headless Chromium on the served web viewer, driven over the DevTools protocol on a pipe
(``--remote-debugging-pipe``: no port, no extra package): console messages, the viewer's own
API (its ``WebHandle``: ``save_recording()`` gives back the recording it holds as RRD bytes)
and a screenshot. Used by tests/view/test_browser.py and tools/view_screenshot.py.
"""

from __future__ import annotations

import base64
import json
import os
import shutil
import subprocess
import tempfile
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

# Keeps the viewer's WebHandle where the protocol can reach it: the page makes it in a local
# variable, so its ``start`` is wrapped as soon as the viewer's script has defined it.
_HOOK = """
document.addEventListener('DOMContentLoaded', () => {
  const wb = (typeof wasm_bindgen !== 'undefined') ? wasm_bindgen : null;
  if (!wb || !wb.WebHandle) { window.__mf_hook = 'no wasm_bindgen.WebHandle'; return; }
  const start = wb.WebHandle.prototype.start;
  wb.WebHandle.prototype.start = function (canvas) {
    window.__mf_handle = this;
    const p = start.call(this, canvas);
    p.then(() => { window.__mf_started = true; },
           (e) => { window.__mf_start_error = String(e); });
    return p;
  };
  window.__mf_hook = 'ok';
});
"""

CHROMIUM_NAMES = ("chromium", "chromium-browser", "google-chrome")


def chromium() -> str | None:
    for name in CHROMIUM_NAMES:
        found = shutil.which(name)
        if found:
            return found
    return None


class BrowserError(Exception):
    pass


@dataclass
class Page:
    """One headless Chromium with one page (``open``), over a DevTools pipe."""

    exe: str
    width: int = 1600
    height: int = 900
    flags: tuple[str, ...] = (
        "--headless=new", "--use-angle=swiftshader", "--enable-unsafe-swiftshader",
        "--ignore-gpu-blocklist", "--enable-webgl", "--no-sandbox", "--no-first-run",
        "--no-default-browser-check", "--disable-background-networking",
    )  # fmt: skip
    stderr: Any = subprocess.DEVNULL  # chromium's own log (a file object, or DEVNULL)
    console: list[str] = field(default_factory=list)  # "level: text" of every message
    errors: list[str] = field(default_factory=list)  # console errors and uncaught exceptions
    _proc: subprocess.Popen[bytes] | None = None
    _id: int = 0
    _session: str | None = None
    _replies: dict[int, dict[str, Any]] = field(default_factory=dict)
    _cond: threading.Condition = field(default_factory=threading.Condition)
    _profile: tempfile.TemporaryDirectory[str] | None = None

    def __enter__(self) -> Page:
        self._profile = tempfile.TemporaryDirectory(prefix="mf-chromium-")
        to_chrome_r, to_chrome_w = os.pipe()
        from_chrome_r, from_chrome_w = os.pipe()

        # Chromium reads commands on fd 3 and writes replies on fd 4.
        def child_fds() -> None:
            os.dup2(to_chrome_r, 3)
            os.dup2(from_chrome_w, 4)

        try:
            self._proc = subprocess.Popen(
                [self.exe, *self.flags, "--remote-debugging-pipe",
                 f"--user-data-dir={self._profile.name}",
                 f"--window-size={self.width},{self.height}", "about:blank"],
                preexec_fn=child_fds,
                stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=self.stderr,
                close_fds=False,
            )  # fmt: skip
        except OSError as exc:
            for fd in (to_chrome_r, to_chrome_w, from_chrome_r, from_chrome_w):
                os.close(fd)
            self._profile.cleanup()
            raise BrowserError(
                f"cannot start the browser {self.exe} ({exc.strerror or exc}): install "
                "Debian's chromium (apt-get install chromium) or pass another one"
            ) from None
        os.close(to_chrome_r)
        os.close(from_chrome_w)
        self._w = os.fdopen(to_chrome_w, "wb", buffering=0)
        self._r = os.fdopen(from_chrome_r, "rb", buffering=0)
        threading.Thread(target=self._read, daemon=True).start()
        return self

    def __exit__(self, *exc: object) -> None:
        p, self._proc = self._proc, None
        if p is not None:
            try:
                self._w.close()
            except OSError:
                pass
            p.terminate()
            try:
                p.wait(10)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()
        if self._profile is not None:
            shutil.rmtree(self._profile.name, ignore_errors=True)

    # --- protocol ----------------------------------------------------------------------------

    def _read(self) -> None:
        buf = b""
        while True:
            chunk = self._r.read(65536)
            if not chunk:
                with self._cond:
                    self._replies[-1] = {"error": "chromium closed the pipe"}
                    self._cond.notify_all()
                return
            buf += chunk
            while b"\0" in buf:
                raw, buf = buf.split(b"\0", 1)
                self._on_message(json.loads(raw))

    def _on_message(self, msg: dict[str, Any]) -> None:
        method = msg.get("method")
        if method == "Runtime.consoleAPICalled":
            p = msg["params"]
            text = " ".join(str(a.get("value", a.get("description", ""))) for a in p["args"])
            self.console.append(f"{p['type']}: {text}")
            if p["type"] in ("error", "assert"):
                self.errors.append(text)
        elif method == "Runtime.exceptionThrown":
            d = msg["params"]["exceptionDetails"]
            self.errors.append(d.get("exception", {}).get("description", d.get("text", "")))
        elif method == "Log.entryAdded":
            e = msg["params"]["entry"]
            self.console.append(f"{e['level']}: {e['text']}")
            if e["level"] == "error":
                self.errors.append(e["text"])
        if "id" in msg:
            with self._cond:
                self._replies[msg["id"]] = msg
                self._cond.notify_all()

    def call(self, method: str, params: dict[str, Any] | None = None,
             timeout_s: float = 30.0, session: bool = True) -> dict[str, Any]:  # fmt: skip
        self._id += 1
        mid = self._id
        msg: dict[str, Any] = {"id": mid, "method": method, "params": params or {}}
        if session and self._session is not None:
            msg["sessionId"] = self._session
        self._w.write(json.dumps(msg).encode() + b"\0")
        deadline = time.monotonic() + timeout_s
        with self._cond:
            while mid not in self._replies and -1 not in self._replies:
                left = deadline - time.monotonic()
                if left <= 0:
                    raise BrowserError(f"{method}: no reply within {timeout_s:.0f} s")
                self._cond.wait(left)
            reply = self._replies.pop(mid, self._replies.get(-1, {}))
        if "error" in reply:
            raise BrowserError(f"{method}: {reply['error']}")
        return dict(reply.get("result", {}))

    def open(self, url: str) -> None:
        target = self.call("Target.createTarget", {"url": "about:blank"}, session=False)
        att = self.call(
            "Target.attachToTarget",
            {"targetId": target["targetId"], "flatten": True},
            session=False,
        )
        self._session = att["sessionId"]
        for m in ("Runtime.enable", "Log.enable", "Page.enable"):
            self.call(m)
        self.call("Emulation.setDeviceMetricsOverride",
                  {"width": self.width, "height": self.height, "deviceScaleFactor": 1,
                   "mobile": False})  # fmt: skip
        self.call("Page.addScriptToEvaluateOnNewDocument", {"source": _HOOK})
        self.call("Page.navigate", {"url": url})

    def evaluate(self, expr: str, timeout_s: float = 30.0) -> Any:
        r = self.call("Runtime.evaluate", {"expression": expr, "returnByValue": True,
                                           "awaitPromise": True}, timeout_s)  # fmt: skip
        if "exceptionDetails" in r:
            raise BrowserError(f"{expr}: {r['exceptionDetails'].get('text')}")
        return r.get("result", {}).get("value")

    def wait_for(self, expr: str, timeout_s: float) -> Any:
        """Poll ``expr`` in the page until it is truthy (the page gives no event for it)."""
        deadline = time.monotonic() + timeout_s
        while True:
            try:
                v = self.evaluate(expr, timeout_s=max(1.0, deadline - time.monotonic()))
            except BrowserError:  # the page's thread busy (Wasm compiling) past the deadline
                v = None
            if v:
                return v
            if time.monotonic() > deadline:
                raise BrowserError(f"page: {expr} still false after {timeout_s:.0f} s")
            time.sleep(0.25)

    def viewer_recording(self, timeout_s: float = 60.0) -> bytes:
        """The recording the viewer holds, through its own API (``save_recording``)."""
        b64 = self.evaluate(
            "(() => { const b = window.__mf_handle.save_recording(); let s = '';"
            " for (let i = 0; i < b.length; i += 32768)"
            "   s += String.fromCharCode.apply(null, b.subarray(i, i + 32768));"
            " return btoa(s); })()",
            timeout_s,
        )
        return base64.b64decode(b64)

    def screenshot(self, path: Path) -> None:
        r = self.call("Page.captureScreenshot", {"format": "png"}, timeout_s=180.0)
        path.write_bytes(base64.b64decode(r["data"]))
