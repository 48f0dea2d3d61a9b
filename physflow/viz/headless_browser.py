"""Drive a headless Chromium over the DevTools protocol: open a page, wait, evaluate, screenshot.

Used to test the viewer in a real browser and to take the README screenshots. Needs only the
``chromium`` executable (Debian package ``chromium``) and the ``websockets`` package (a viser
dependency). WebGL runs on SwiftShader, Chromium's CPU rasteriser, so no GPU is needed.
"""

from __future__ import annotations

import base64
import itertools
import json
import os
import shutil
import subprocess
import tempfile
import time
from pathlib import Path

__all__ = ["BrowserError", "HeadlessChromium", "find_chromium"]

_CANDIDATES = ("chromium", "chromium-browser", "google-chrome", "google-chrome-stable")


class BrowserError(RuntimeError):
    """Chromium could not be started, or a page did not answer in time."""


def find_chromium() -> str | None:
    """Path of a Chromium/Chrome executable (``$PHYSFLOW_CHROMIUM`` first), or None."""
    override = os.environ.get("PHYSFLOW_CHROMIUM")
    if override:
        return override if os.access(override, os.X_OK) else None
    for name in _CANDIDATES:
        path = shutil.which(name)
        if path:
            return path
    return None


class HeadlessChromium:
    """One headless Chromium process with one page, controlled over the DevTools websocket.

    Use as a context manager; the process and its temporary profile are removed on exit.

    Args:
        width, height: viewport size [px].
        start_timeout: seconds to wait for the DevTools endpoint.
        executable: Chromium binary; default :func:`find_chromium`.
        offline: block name resolution of every host but localhost, so a page that needs the
            network (a CDN script, a web font) fails visibly instead of loading it.
    """

    def __init__(self, *, width: int = 1280, height: int = 800, start_timeout: float = 30.0,
                 executable: str | None = None, offline: bool = True):
        self.width, self.height = int(width), int(height)
        self.offline = bool(offline)
        self.start_timeout = float(start_timeout)
        self.executable = executable or find_chromium()
        if self.executable is None:
            raise BrowserError("no Chromium found: install Debian's `chromium` package or set PHYSFLOW_CHROMIUM")
        self._ids = itertools.count(1)
        self._proc: subprocess.Popen | None = None
        self._profile: str | None = None
        self._ws = None

    # -- lifecycle ---------------------------------------------------------------------------
    def __enter__(self) -> "HeadlessChromium":
        self.start()
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def start(self) -> None:
        """Launch Chromium and attach to its first page target."""
        from websockets.sync.client import connect

        self._profile = tempfile.mkdtemp(prefix="physflow-chromium-")
        args = [
            self.executable, "--headless=new", "--no-sandbox", "--disable-dev-shm-usage",
            "--use-angle=swiftshader", "--enable-unsafe-swiftshader", "--ignore-gpu-blocklist",
            "--no-first-run", "--no-default-browser-check", "--disable-extensions", "--mute-audio",
            "--disable-background-networking", "--disable-component-update",
            f"--window-size={self.width},{self.height}", f"--user-data-dir={self._profile}",
            "--remote-debugging-address=127.0.0.1", "--remote-debugging-port=0",
        ]
        if self.offline:  # every host name but localhost fails to resolve: the page must be self-contained
            args.append("--host-resolver-rules=MAP * ~NOTFOUND, EXCLUDE localhost, EXCLUDE 127.0.0.1")
        args.append("about:blank")
        self._proc = subprocess.Popen(args, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
        port_file = Path(self._profile) / "DevToolsActivePort"
        deadline = time.monotonic() + self.start_timeout
        while not (port_file.is_file() and port_file.read_text().count("\n") >= 1):
            if self._proc.poll() is not None:
                err = self._proc.stderr.read().decode(errors="replace")[-2000:]
                self.close()
                raise BrowserError(f"Chromium exited with code {self._proc.returncode}: {err}")
            if time.monotonic() > deadline:
                self.close()
                raise BrowserError(f"Chromium did not open its DevTools port within {self.start_timeout} s")
            time.sleep(0.05)
        port = int(port_file.read_text().splitlines()[0])
        target = self._page_target(port, deadline)
        self._ws = connect(target, max_size=64 * 2**20, open_timeout=self.start_timeout)
        self.send("Page.enable")
        self.send("Runtime.enable")
        self.send("Emulation.setDeviceMetricsOverride",
                  width=self.width, height=self.height, deviceScaleFactor=1, mobile=False)

    def _page_target(self, port: int, deadline: float) -> str:
        import urllib.request

        while True:
            try:
                with urllib.request.urlopen(f"http://127.0.0.1:{port}/json/list", timeout=5) as resp:
                    pages = [t for t in json.load(resp) if t.get("type") == "page"]
                if pages:
                    return pages[0]["webSocketDebuggerUrl"]
            except OSError:
                pass
            if time.monotonic() > deadline:
                raise BrowserError("Chromium's DevTools endpoint listed no page")
            time.sleep(0.1)

    def close(self) -> None:
        """Stop Chromium (terminate, then kill after 5 s) and delete its profile."""
        if self._ws is not None:
            try:
                self._ws.close()
            except Exception:  # noqa: BLE001  (closing a dead socket is not an error here)
                pass
            self._ws = None
        if self._proc is not None and self._proc.poll() is None:
            self._proc.terminate()
            try:
                self._proc.wait(timeout=5)
            except subprocess.TimeoutExpired:
                self._proc.kill()
                self._proc.wait(timeout=5)
        if self._proc is not None and self._proc.stderr is not None:
            self._proc.stderr.close()
        self._proc = None
        if self._profile is not None:
            shutil.rmtree(self._profile, ignore_errors=True)
            self._profile = None

    # -- protocol ----------------------------------------------------------------------------
    def send(self, method: str, timeout: float = 30.0, **params) -> dict:
        """Call a DevTools method and return its ``result``; events in between are dropped."""
        if self._ws is None:
            raise BrowserError("browser is not started")
        msg_id = next(self._ids)
        self._ws.send(json.dumps({"id": msg_id, "method": method, "params": params}))
        deadline = time.monotonic() + timeout
        while True:
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                raise BrowserError(f"DevTools call {method} got no answer within {timeout} s")
            try:
                reply = json.loads(self._ws.recv(timeout=remaining))
            except TimeoutError:
                continue
            if reply.get("id") == msg_id:
                if "error" in reply:
                    raise BrowserError(f"DevTools call {method} failed: {reply['error']}")
                return reply.get("result", {})

    def navigate(self, url: str) -> None:
        """Load ``url`` in the page."""
        result = self.send("Page.navigate", url=url)
        if result.get("errorText"):
            raise BrowserError(f"could not open {url}: {result['errorText']}")

    def evaluate(self, expression: str):
        """Evaluate a JavaScript expression in the page and return its JSON value."""
        result = self.send("Runtime.evaluate", expression=expression, returnByValue=True, awaitPromise=True)
        if "exceptionDetails" in result:
            raise BrowserError(f"JavaScript error in {expression!r}: {result['exceptionDetails'].get('text')}")
        return result.get("result", {}).get("value")

    def wait_for(self, expression: str, timeout: float = 30.0, interval: float = 0.25):
        """Poll ``expression`` until it is truthy; return its value or raise after ``timeout`` s."""
        deadline = time.monotonic() + timeout
        value = None
        while time.monotonic() < deadline:
            value = self.evaluate(expression)
            if value:
                return value
            time.sleep(interval)
        raise BrowserError(f"timed out after {timeout} s waiting for {expression!r} (last value {value!r})")

    def screenshot_png(self, timeout: float = 120.0) -> bytes:
        """PNG bytes of the viewport (software WebGL can take long for a heavy scene)."""
        data = self.send("Page.captureScreenshot", timeout=timeout, format="png")["data"]
        return base64.b64decode(data)
