"""Open a running viewer in headless Chromium, wait for its scene, and measure what is drawn.

``inspect_viewer`` returns a ``PageCheck``: the screenshot, whether a WebGL canvas and the
timeline slider exist, and how much of the canvas differs from the background. The viewer test
and ``physflow view --screenshot`` both use it.
"""

from __future__ import annotations

import io
import os
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from physflow.files import write_bytes_atomic
from physflow.viz.headless_browser import BrowserError, HeadlessChromium

__all__ = ["PageCheck", "inspect_viewer", "content_fraction", "decode_png", "save_png_atomic"]

# The page is ready when a canvas has a size and the timeline slider is in the DOM.
_CANVAS_JS = """(() => { const c = [...document.querySelectorAll('canvas')]
  .map(e => e.getBoundingClientRect()).filter(r => r.width > 100 && r.height > 100);
  return c.length ? {x: c[0].x, y: c[0].y, width: c[0].width, height: c[0].height} : null; })()"""
_SLIDER_JS = """(() => { const label = %s;
  const hit = [...document.querySelectorAll('label, p, div')].find(e => e.childElementCount === 0
     && e.textContent.trim() === label);
  if (!hit) return null;
  let box = hit; let thumb = null;
  for (let i = 0; i < 6 && box && !thumb; i++) {
    box = box.parentElement; thumb = box && box.querySelector('[role=slider]'); }
  return thumb ? {min: +thumb.getAttribute('aria-valuemin'), max: +thumb.getAttribute('aria-valuemax'),
                  now: +thumb.getAttribute('aria-valuenow')} : null; })()"""
# viser warns once about software WebGL; close that toast so it does not cover the scene.
_CLOSE_TOASTS_JS = """(() => { let n = 0; document.querySelectorAll('.mantine-Notification-closeButton')
  .forEach(b => { b.click(); n++; }); return n; })()"""


@dataclass
class PageCheck:
    """What the browser saw: PNG bytes, canvas rectangle [px], the slider's aria values, pixels."""

    png: bytes
    canvas: dict
    slider: dict | None
    image: np.ndarray  # (H, W, 3) uint8
    content_fraction: float  # share of canvas pixels that differ from the background colour


def decode_png(png: bytes) -> np.ndarray:
    """(H, W, 3) uint8 RGB of PNG bytes."""
    import imageio.v3 as iio

    img = iio.imread(io.BytesIO(png), extension=".png")
    return np.asarray(img)[..., :3]


def save_png_atomic(path: str | os.PathLike, png: bytes) -> Path:
    """Write PNG bytes to ``path`` through a temporary file renamed into place (mode 0644)."""
    path = Path(path)
    if not png.startswith(b"\x89PNG"):
        raise ValueError(f"{path}: the bytes to save are not a PNG image")
    return write_bytes_atomic(path, png)


def content_fraction(image: np.ndarray, canvas: dict, *, threshold: int = 40) -> float:
    """Share of the canvas's pixels farther than ``threshold`` (max channel difference) from the
    canvas's most common colour, the background. A blank canvas gives ~0."""
    x0, y0 = int(canvas["x"]), int(canvas["y"])
    crop = image[y0:y0 + int(canvas["height"]), x0:x0 + int(canvas["width"])].astype(np.int32)
    flat = crop.reshape(-1, 3)
    colours, counts = np.unique(flat, axis=0, return_counts=True)
    background = colours[np.argmax(counts)]
    return float((np.abs(flat - background).max(axis=1) > threshold).mean())


def inspect_viewer(url: str, *, timeline_label: str, width: int = 1280, height: int = 800,
                   timeout: float = 40.0, min_content: float = 0.01, settle: float = 1.0,
                   browser: HeadlessChromium | None = None) -> PageCheck:
    """Load ``url``, wait (at most ``timeout`` s) for canvas, slider and drawn scene; screenshot it.

    The scene counts as drawn once two screenshots ``settle`` s apart both show a
    ``content_fraction`` above ``min_content`` that differs by less than 0.002 (meshes arrive
    last). Pass ``browser`` to reuse an open one (its page is navigated).
    """
    import json

    own = browser is None
    browser = browser or HeadlessChromium(width=width, height=height)
    if own:
        browser.start()
    try:
        deadline = time.monotonic() + timeout
        browser.navigate(url)
        canvas = browser.wait_for(_CANVAS_JS, timeout=max(deadline - time.monotonic(), 1.0))
        slider_js = _SLIDER_JS % json.dumps(timeline_label)
        browser.wait_for(slider_js, timeout=max(deadline - time.monotonic(), 1.0))
        fraction, image, png = 0.0, None, b""
        previous = 0.0
        while time.monotonic() < deadline:
            browser.evaluate(_CLOSE_TOASTS_JS)
            time.sleep(settle)
            png = browser.screenshot_png()
            image = decode_png(png)
            fraction = content_fraction(image, canvas)
            if fraction >= min_content and abs(fraction - previous) < 0.002:  # drawn and settled
                break
            previous = fraction
        else:
            raise BrowserError(f"the 3D canvas at {url} stayed blank for {timeout} s "
                               f"(non-background share {fraction:.4f} < {min_content})")
        slider = browser.evaluate(slider_js)
        return PageCheck(png=png, canvas=canvas, slider=slider, image=image, content_fraction=fraction)
    finally:
        if own:
            browser.close()
