"""Flow images: an object flow back-projected onto the first frame as coloured tracks.

NovaFlow's rejection-sampling input (one numbered image per candidate) and the user's first
look at a flow. Written as PNG atomically (temp file + rename).
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from physflow.flow.geometry import project
from physflow.files import write_bytes_atomic
from physflow.flow.types import ObjectFlow


def candidate_caption(index: int, label: str, *, cost: float | None, failed_checks=(), selected: bool,
                      selected_index: int | None = None, selected_cost: float | None = None,
                      error: str | None = None) -> list[str]:
    """What a flow candidate's image (and the viewer) says about it: one to three short lines.

    The first line names the candidate and the selector's verdict with its cost
    (``GeometricSelector``'s dimensionless cost, lower is better): ``selected``, ``rejected``
    (it failed a plausibility check: the checks follow) or ``not selected`` (plausible, but
    the selected one costs less). ``error``: the candidate yielded no flow.
    """
    head = f"#{index} {label}"
    if error is not None:
        return [f"{head}: no flow", error[:80]]
    cost_text = "" if cost is None else f", cost {cost:.3g}"
    failed = list(failed_checks)
    if selected:
        verdict = "SELECTED" + (" (least implausible)" if failed else "")
    elif failed:
        verdict = "rejected"
    else:
        verdict = "not selected"
        if selected_cost is not None and selected_index is not None:
            cost_text += f" > #{selected_index}'s {selected_cost:.3g}"
    lines = [f"{head}: {verdict}{cost_text}"]
    if failed:
        lines.append("failed: " + "; ".join(failed))
    return lines


def _draw_caption(img: np.ndarray, lines: list[str]) -> None:
    """White box with black text at the top left, each line shrunk to fit the width."""
    import cv2

    h, w = img.shape[:2]
    y = 4
    for i, line in enumerate(lines):
        scale = h / (400 if i == 0 else 520)
        (tw, th), base = cv2.getTextSize(line, cv2.FONT_HERSHEY_SIMPLEX, scale, 1 + (i == 0))
        if tw > w - 16:  # shrink a long line to fit the width
            scale *= (w - 16) / tw
            (tw, th), base = cv2.getTextSize(line, cv2.FONT_HERSHEY_SIMPLEX, scale, 1 + (i == 0))
        cv2.rectangle(img, (4, y), (12 + tw, y + 8 + th + base), (255, 255, 255), -1)
        cv2.putText(img, line, (8, y + 4 + th), cv2.FONT_HERSHEY_SIMPLEX, scale, (0, 0, 0), 1 + (i == 0), cv2.LINE_AA)
        y += 8 + th + base


def draw_flow_image(first_frame: np.ndarray, flow: ObjectFlow, intrinsics: np.ndarray,
                    world_to_camera: np.ndarray, *, label: str | list[str] | None = None,
                    max_tracks: int = 150, seed: int = 0) -> np.ndarray:
    """(H, W, 3) uint8 RGB: ``first_frame`` with up to ``max_tracks`` tracks drawn on it.

    Each track is a polyline over its visible frames, coloured by its start position (so
    neighbouring tracks share hues), with a dot at the start and a bigger dot at the end.
    ``label``: a caption (one line, or a list of lines, e.g. :func:`candidate_caption`).
    """
    import cv2

    img = np.ascontiguousarray(first_frame[..., ::-1].copy())  # cv2 draws in BGR
    h, w = img.shape[:2]
    rng = np.random.default_rng(seed)
    k = flow.point_count
    pick = np.sort(rng.choice(k, size=min(k, max_tracks), replace=False))
    px, depth = project(flow.points[:, pick], intrinsics, world_to_camera)
    ok = flow.visible[:, pick] & (depth > 0) & np.isfinite(px).all(axis=2)
    drawn = ok.any(axis=0)
    first = px[np.argmax(ok, axis=0), np.arange(len(pick))]  # re-seeded tracks start after frame 0
    x = np.where(drawn, first[:, 0], 0.0)
    lo, hi = (x[drawn].min(), x[drawn].max()) if drawn.any() else (0.0, 1.0)
    hue = ((x - lo) / (hi - lo + 1e-9) * 150).clip(0, 150).astype(np.uint8)
    colours = cv2.cvtColor(np.stack([hue, np.full_like(hue, 255), np.full_like(hue, 255)], -1)[None],
                           cv2.COLOR_HSV2BGR)[0]
    thick = max(1, round(w / 400))
    for j in range(len(pick)):
        c = tuple(int(v) for v in colours[j])
        vis = np.nonzero(ok[:, j])[0]
        if len(vis) == 0:
            continue
        pts = np.clip(px[vis, j], -w, 2 * w).round().astype(np.int32)
        cv2.polylines(img, [pts.reshape(-1, 1, 2)], False, c, thick, cv2.LINE_AA)
        cv2.circle(img, tuple(int(v) for v in pts[0]), thick + 1, c, -1, cv2.LINE_AA)
        cv2.circle(img, tuple(int(v) for v in pts[-1]), 2 * thick + 1, c, -1, cv2.LINE_AA)
    if label:
        _draw_caption(img, [label] if isinstance(label, str) else list(label))
    return img[..., ::-1].copy()


def write_png_atomic(path: str | os.PathLike, rgb: np.ndarray) -> Path:
    """Write an (H, W, 3) uint8 RGB image as PNG via a temp file renamed into place."""
    import cv2

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    ok, buf = cv2.imencode(".png", np.ascontiguousarray(rgb[..., ::-1]))
    if not ok:
        raise OSError(f"{path}: PNG encoding failed")
    return write_bytes_atomic(path, buf.tobytes())


def write_flow_images(out_dir: str | os.PathLike, first_frames, flows, intrinsics: np.ndarray,
                      world_to_camera: np.ndarray, *, prefix: str = "flow") -> list[Path]:
    """One numbered PNG per candidate: ``<out_dir>/<prefix>_<i>.png`` labelled ``#i``.

    ``first_frames`` is a list of (H, W, 3) uint8 (one per flow) or a single frame for all.
    """
    flows = list(flows)
    if isinstance(first_frames, np.ndarray) and first_frames.ndim == 3:
        first_frames = [first_frames] * len(flows)
    if len(first_frames) != len(flows):
        raise ValueError(f"write_flow_images: {len(first_frames)} frames for {len(flows)} flows")
    images = [draw_flow_image(f, fl, intrinsics, world_to_camera, label=f"#{i}")
              for i, (f, fl) in enumerate(zip(first_frames, flows))]
    return [write_png_atomic(Path(out_dir) / f"{prefix}_{i}.png", img) for i, img in enumerate(images)]
