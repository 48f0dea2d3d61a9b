"""The simulator demo: the PhysTwin-sized rope dragged across a table by one controller point.

Writes a picture (``rope_drag.png``: top and side views at a few instants) and a short video
(``rope_drag.mp4``) into the output folder, and returns a summary of the motion.
"""

from __future__ import annotations

import os
import time

import numpy as np

from physflow.files import write_atomic, write_figure_atomic
from physflow.sim import SimParams, Solver, reference_rope


def drag_path(frames: int, fps: float) -> np.ndarray:
    """Controller velocity per frame [m/s], (frames, 3): lift, drag in an arc, lower."""
    t = np.arange(frames) / fps
    duration = frames / fps
    v = np.zeros((frames, 3))
    phase = t / duration
    v[:, 0] = 0.25 * np.sin(np.pi * phase)            # forward, smooth start and stop
    v[:, 1] = 0.20 * np.cos(np.pi * phase)            # sideways: the rope sweeps an arc
    v[:, 2] = np.where(phase < 0.1, 0.2, np.where(phase > 0.9, -0.2, 0.0))  # lift, then lower
    return v


def simulate_drag(*, frames: int = 60, device: str = "cpu"):
    """Simulate the drag; returns (positions (frames+1, N, 3), controller (frames+1, 3), springs, fps)."""
    params = SimParams(dt=5e-5, substeps=667)
    b = reference_rope(height=0.005)
    end = b.positions()[:6].mean(axis=0)  # the first ring: one end of the rope
    c = b.add_controller(end)
    b.attach_controller(c, radius=0.015)
    model = b.finalize(device, params=params)
    state, control = model.state(), model.control()
    solver = Solver(model)
    fps = 1.0 / params.frame_dt
    traj, ctrl = [state.positions()[0]], [state.controller_positions()[0, 0]]
    for v in drag_path(frames, fps):
        control.set_controller_velocity(v[None])
        solver.simulate(state, control, frames=1)
        traj.append(state.positions()[0])
        ctrl.append(state.controller_positions()[0, 0])
    return np.array(traj), np.array(ctrl), model.spring_indices.numpy(), fps


def _draw(ax_top, ax_side, q, c, color, label=None):
    ax_top.plot(q[:, 0], q[:, 1], ".", ms=1.5, color=color, label=label)
    ax_top.plot(c[0], c[1], "x", color="k", ms=6)
    ax_side.plot(q[:, 0], q[:, 2], ".", ms=1.5, color=color)
    ax_side.plot(c[0], c[2], "x", color="k", ms=6)


def render(traj, ctrl, fps, out_dir: str) -> tuple[str, str]:
    """Write rope_drag.png and rope_drag.mp4 into ``out_dir`` (atomically); returns their paths."""
    import imageio.v2 as imageio
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    os.makedirs(out_dir, exist_ok=True)
    lo, hi = traj.reshape(-1, 3).min(0) - 0.05, traj.reshape(-1, 3).max(0) + 0.05
    fig, (top, side) = plt.subplots(2, 1, figsize=(7, 7), gridspec_kw={"height_ratios": [3, 1]})
    keys = np.linspace(0, len(traj) - 1, 5).astype(int)
    for k, colour in zip(keys, plt.cm.viridis(np.linspace(0, 1, len(keys)))):
        _draw(top, side, traj[k], ctrl[k], colour, label=f"t = {k / fps:.2f} s")
    for ax, (a, b), name in ((top, (0, 1), "y"), (side, (0, 2), "z")):
        ax.set_xlim(lo[a], hi[a]); ax.set_ylim(lo[b] if b != 2 else -0.01, hi[b])
        ax.set_xlabel("x [m]"); ax.set_ylabel(f"{name} [m]"); ax.set_aspect("equal")
    side.axhline(0.0, color="0.5", lw=1)
    top.legend(loc="upper left", fontsize=8, markerscale=6)
    top.set_title("PhysTwin rope (432 particles) dragged by a controller point (x)")
    fig.tight_layout()
    png = os.path.join(out_dir, "rope_drag.png")
    write_figure_atomic(png, fig, dpi=110)

    mp4 = os.path.join(out_dir, "rope_drag.mp4")

    def write_video(path):
        fig, (top, side) = plt.subplots(2, 1, figsize=(6.4, 6.4), gridspec_kw={"height_ratios": [3, 1]})
        with imageio.get_writer(path, format="FFMPEG", fps=min(fps, 30), codec="libx264", macro_block_size=16) as w:
            for q, c in zip(traj, ctrl):
                top.cla(); side.cla()
                _draw(top, side, q, c, "tab:orange")
                top.set_xlim(lo[0], hi[0]); top.set_ylim(lo[1], hi[1]); top.set_aspect("equal")
                side.set_xlim(lo[0], hi[0]); side.set_ylim(-0.01, hi[2]); side.axhline(0.0, color="0.5")
                fig.canvas.draw()
                w.append_data(np.asarray(fig.canvas.buffer_rgba())[..., :3])
        plt.close(fig)

    write_atomic(mp4, write_video)
    return png, mp4


def main(out_dir: str = "out/demo", frames: int = 60, device: str = "cpu") -> dict:
    t0 = time.perf_counter()
    traj, ctrl, springs, fps = simulate_drag(frames=frames, device=device)
    sim_s = time.perf_counter() - t0
    png, mp4 = render(traj, ctrl, fps, out_dir)
    summary = {
        "particles": traj.shape[1], "springs": len(springs), "frames": frames, "fps": fps,
        "sim_seconds": sim_s, "min_height_m": float(traj[..., 2].min()),
        "rope_displacement_m": float(np.linalg.norm(traj[-1].mean(0) - traj[0].mean(0))),
        "picture": png, "video": mp4,
    }
    return summary
