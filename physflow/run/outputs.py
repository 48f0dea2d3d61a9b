"""What a run writes besides the viewer's files: video.mp4, plots, and the summary table.

The recorder collects, once per control step, the human-render frame (every ``every`` steps),
the robot's qpos and the rope particles (rope task). Plots are PNGs drawn with matplotlib's Agg
backend: the MPC's planned cost per step and the tracking error over the execution.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from physflow.files import write_atomic, write_figure_atomic


def _np(x) -> np.ndarray:
    return x.detach().cpu().numpy() if hasattr(x, "detach") else np.asarray(x)


class StepRecorder:
    """Callback for every control step: video frames, qpos (T,J), rope particles (T,N,3)."""

    def __init__(self, video: bool, every: int) -> None:
        self.video, self.every = bool(video), int(every)
        self.frames: list[np.ndarray] = []
        self.qpos: list[np.ndarray] = []
        self.particles: list[np.ndarray] = []
        self.count = 0

    def __call__(self, env) -> None:
        u = env.unwrapped
        self.qpos.append(_np(u.agent.robot.get_qpos())[0].astype(np.float64))
        if hasattr(u, "rope_positions"):
            self.particles.append(u.rope_positions().astype(np.float32))
        if self.video and self.count % self.every == 0:
            self.frames.append(_np(env.render())[0].astype(np.uint8))
        self.count += 1


def write_video(path: Path, frames: list, fps: float) -> Path | None:
    """H.264 mp4 of (H,W,3) uint8 frames, written atomically (None if there are none)."""
    import imageio.v2 as imageio

    if not frames:
        return None
    shape = np.shape(frames[0])
    bad = next((i for i, f in enumerate(frames) if np.shape(f) != shape or np.asarray(f).dtype != np.uint8), None)
    if len(shape) != 3 or shape[2] != 3 or bad is not None:  # checked first: ffmpeg outlives a failed writer
        i = 0 if bad is None else bad
        raise ValueError(f"write_video: frame {i} is {np.asarray(frames[i]).dtype} {np.shape(frames[i])}; every frame "
                         f"must be uint8 (H, W, 3) like frame 0 {shape}")

    def encode(tmp: str) -> None:
        with imageio.get_writer(tmp, fps=fps, codec="libx264", quality=7, macro_block_size=8) as w:
            for f in frames:
                w.append_data(f)

    return write_atomic(path, encode)


def plot_series(path: Path, series: dict, *, title: str, xlabel: str, ylabel: str, log: bool = False) -> Path:
    """One PNG with a line per ``{label: (x, y)}``, written atomically."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(5.5, 3.2), dpi=110)
    for label, (x, y) in series.items():
        ax.plot(x, y, marker=".", label=label)
    ax.set(title=title, xlabel=xlabel, ylabel=ylabel)
    if log:
        ax.set_yscale("log")
    ax.grid(alpha=0.3)
    if len(series) > 1:
        ax.legend()
    fig.tight_layout()
    return write_figure_atomic(path, fig)


def summary_table(results: dict) -> str:
    """Plain-text summary of one run's results.json."""
    from physflow.viz.run_files import candidate_captions

    rows = [("task", results["task"]), ("robot", results["robot"]), ("seed", results["seed"]),
            ("success", "yes" if results["success"] else f"no ({results.get('failure_class')})")]
    rows += [(f"flow candidate {i}", " / ".join(lines)) for i, lines in enumerate(candidate_captions(results))]
    rows += [(f"metric {k}", f"{v:.4g}" if isinstance(v, float) else str(v)) for k, v in results["metrics"].items()]
    rows += [(f"seconds {k}", f"{v:.2f}") for k, v in results["seconds"].items()]
    width = max(len(k) for k, _ in rows)
    line = "-" * (width + 24)
    return "\n".join([line] + [f"{k:<{width}}  {v}" for k, v in rows] + [line])


def format_table(header: list[str], rows: list[list]) -> str:
    """A Markdown table (also readable as plain text)."""
    cells = [[str(c) for c in header]] + [[str(c) for c in r] for r in rows]
    widths = [max(len(r[i]) for r in cells) for i in range(len(header))]
    fmt = lambda r: "| " + " | ".join(c.ljust(w) for c, w in zip(r, widths)) + " |"  # noqa: E731
    return "\n".join([fmt(cells[0]), "|" + "|".join("-" * (w + 2) for w in widths) + "|"] + [fmt(r) for r in cells[1:]])
