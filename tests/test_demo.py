"""The simulator demo writes its picture and video, and the grasped end follows the controller."""

import imageio.v2 as imageio
import numpy as np

from physflow.run.demo import main, simulate_drag


def test_demo_writes_picture_and_video(tmp_path):
    s = main(out_dir=str(tmp_path), frames=4)
    assert imageio.imread(s["picture"]).shape[2] in (3, 4)
    frames = imageio.mimread(s["video"], format="FFMPEG")
    assert len(frames) == 5
    assert sorted(p.name for p in tmp_path.iterdir()) == ["rope_drag.mp4", "rope_drag.png"]


def test_grasped_end_follows_the_controller_and_stays_above_table():
    traj, ctrl, _, _ = simulate_drag(frames=6)
    end = traj[:, :6].mean(axis=1)  # the grasped first ring
    offset0 = end[0] - ctrl[0]
    assert np.linalg.norm(ctrl[-1] - ctrl[0]) > 0.02
    assert np.abs((end[-1] - ctrl[-1]) - offset0).max() < 3e-3
    assert traj[..., 2].min() > -1e-3


def test_demo_through_the_cli(tmp_path, capsys):
    import re

    from physflow.cli import main as cli
    from physflow.run.demo import drag_path

    out = tmp_path / "demo"
    assert cli(["demo", "--out", str(out), "--frames", "4"]) == 0
    text = capsys.readouterr().out
    assert re.search(r"rope: 432 particles, \d+ springs; 4 frames at 30 fps", text), text
    dragged = float(re.search(r"dragged ([0-9.]+) m", text).group(1))
    lowest = float(re.search(r"lowest particle at z = (-?[0-9.]+) mm", text).group(1))
    controller_path = np.linalg.norm(drag_path(4, 30.0).sum(axis=0) / 30.0)  # where the held end was taken [m]
    assert 0.001 < dragged <= controller_path + 1e-3
    assert lowest > -1.0
    assert f"wrote {out / 'rope_drag.png'}" in text and f"wrote {out / 'rope_drag.mp4'}" in text
    assert len(imageio.mimread(out / "rope_drag.mp4", format="FFMPEG")) == 5
