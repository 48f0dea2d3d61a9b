"""The viewer in a real browser: a recorded rope run, opened in headless Chromium (offline).

Checks that the page loads with no network but localhost, the 3D canvas is drawn (not blank,
the rope's orange particles visible), the timeline slider spans the run's duration, moving it
moves the rope, and toggling the spring-mass layer removes it. Skips only without Chromium.
"""

from __future__ import annotations

import socket
import time

import numpy as np
import pytest

from physflow.viz.headless_browser import BrowserError, HeadlessChromium, find_chromium

pytestmark = pytest.mark.skipif(
    find_chromium() is None,
    reason="no Chromium executable (install Debian's `chromium` package, as scripts/install_system.sh does)")


def orange_mask(image: np.ndarray) -> np.ndarray:
    """(H, W) bool: pixels of the spring-mass particles' orange (red high, green middle, blue low)."""
    r, g, b = (image[..., i].astype(np.int32) for i in range(3))
    return (r > 150) & (r - g > 50) & (g - b > 30)


def _free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


def _shift(a: np.ndarray, b: np.ndarray) -> float:
    """Distance [px] between the centroids of two non-empty masks."""
    (ya, xa), (yb, xb) = np.nonzero(a), np.nonzero(b)
    return float(np.hypot(xa.mean() - xb.mean(), ya.mean() - yb.mean()))


def _poll_orange(browser, done, timeout: float = 30.0) -> np.ndarray:
    """Screenshot every 0.5 s until ``done(orange mask)`` or ``timeout``; returns the last mask."""
    from physflow.viz.screenshot import decode_png

    deadline = time.monotonic() + timeout
    while True:
        mask = orange_mask(decode_png(browser.screenshot_png()))
        if done(mask) or time.monotonic() > deadline:
            return mask
        time.sleep(0.5)


@pytest.mark.slow  # ~15 s on an idle 2-core CPU (software WebGL), up to ~55 s on a loaded one
def test_viewer_draws_rope_run_in_headless_chromium(tmp_path):
    from physflow.viz.screenshot import inspect_viewer
    from demo_run import write_demo_rope_run
    from physflow.viz.run_files import load_run
    from physflow.viz.viewer import TIMELINE_LABEL, RunViewer

    run = load_run(write_demo_rope_run(tmp_path / "run", small=True))
    port = _free_port()
    viewer = RunViewer(run, port=port, robot_meshes="collision", shadows=False)
    try:
        assert viewer.url == f"http://127.0.0.1:{port}"
        with HeadlessChromium(width=960, height=600, offline=True) as browser:
            with pytest.raises(BrowserError, match="ERR_NAME_NOT_RESOLVED"):  # no network but localhost
                browser.navigate("http://example.com/")
            start = inspect_viewer(viewer.url, timeline_label=TIMELINE_LABEL, browser=browser, timeout=60)
            assert start.content_fraction > 0.02, "3D canvas is (nearly) blank"
            assert start.slider == {"min": 0, "max": pytest.approx(run.duration), "now": 0}
            play_js = "[...document.querySelectorAll('button')].some(b => b.textContent.trim() === 'Play')"
            assert browser.evaluate(play_js), "no Play button on the page"
            rope_start = orange_mask(start.image)
            assert rope_start.sum() > 200, "the rope's particles are not on screen"

            # The timeline drives the scene: at the end of the run the rope has been pulled straight.
            viewer.time_slider.value = run.duration
            slider_now = "+document.querySelector('[role=slider]').getAttribute('aria-valuenow')"
            assert browser.wait_for(f"{slider_now} > 0.9 * {run.duration}", timeout=20)
            rope_end = _poll_orange(browser, lambda m: m.sum() > 200 and _shift(rope_start, m) > 8)
            assert _shift(rope_start, rope_end) > 8, "the rope did not move on screen when the timeline moved"

            # Layer toggle: hiding the spring-mass object removes its orange from the canvas.
            viewer.layer_checkboxes["Spring-mass"].value = False
            hidden = _poll_orange(browser, lambda m: m.sum() <= 0.05 * rope_end.sum())
            assert hidden.sum() <= 0.05 * rope_end.sum(), f"{hidden.sum()} orange pixels remain with the layer off"
    finally:
        viewer.stop()
    with pytest.raises(ConnectionRefusedError):  # the server is gone
        socket.create_connection(("127.0.0.1", port), timeout=5).close()
