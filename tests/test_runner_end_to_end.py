"""`physflow run` end to end with tiny budgets: the rope task and one rigid task.

Success is checked against the task's own criterion recomputed from what the run wrote (the
rope's final particles in sim.npz; the cup's metrics), and the run folder is complete: the
viewer's loader reads it and no partial sibling folder is left.
"""

import json
from pathlib import Path

import numpy as np
import pytest

from physflow.cli import main

TINY_ROPE = """
task: PhysflowStraightenRope-v1
robot: panda
seed: 1
camera: {width: 160, height: 120}
flow: {candidates: 1, frame_count: 13, fps: 6.0, track_grid: 12}
deformable: {num_samples: 6, iterations: 1, horizon: 2, max_steps: 5, extra_steps: 0}
execution: {video: true, video_size: 64, video_every: 4}
"""

TINY_CUP = """
task: PhysflowPlaceCup-v1
robot: panda
seed: 0
camera: {width: 240, height: 180}
flow: {candidates: 1, frame_count: 21, fps: 8.0, track_grid: 16}
rigid: {steps_per_waypoint: 2, settle_steps: 4}
execution: {video: false}
"""


def _run(tmp_path: Path, text: str) -> tuple[dict, Path]:
    cfg = tmp_path / "cfg.yaml"
    cfg.write_text(text)
    out = tmp_path / "runs" / "one"
    assert main(["run", str(cfg), "--out", str(out), "--no-progress"]) == 0
    assert [p.name for p in out.parent.iterdir()] == ["one"]  # no partial sibling left behind
    results = json.loads((out / "results.json").read_text())
    for key in ("success", "metrics", "seconds", "failure_class", "layout_version", "selected_flow"):
        assert key in results
    assert results["failure_class"] in (None, "video", "tracking", "grasp", "execution")
    assert (results["failure_class"] is None) == results["success"]
    from physflow.viz.run_files import load_run

    record = load_run(out)
    assert record.scene is not None and record.robot is not None
    return results, out


@pytest.mark.slow
def test_run_rope_task_end_to_end(tmp_path):
    results, out = _run(tmp_path, TINY_ROPE)
    assert results["privileged"] == ["grounding", "robot_hidden", "video_robot_hidden", "sensor_depth", "video_depth",
                                     "selector_goal", "table_height", "rope_particles"]
    assert results["execution"]["particles_held"] > 0
    assert results["execution"]["mpc_steps"] == 5
    assert (out / "video.mp4").stat().st_size > 0
    assert (out / "plots" / "mpc_cost.png").is_file() and (out / "plots" / "tracking_error.png").is_file()
    assert (out / "images" / "candidate_0.png").is_file()
    for module in ("setup", "flow_video", "flow_track", "execute", "total"):
        assert results["seconds"][module] >= 0
    # success is the task's criterion on the rope's final particles (straight within 2 cm, 90 % long)
    from physflow.sim.recording import SpringMassTrajectory

    final = SpringMassTrajectory.load(out / "sim.npz").particle_q[-1].astype(np.float64)
    a, b = final[0], final[-1]
    u = (b - a) / np.linalg.norm(b - a)
    rel = final - a
    deviation = np.linalg.norm(rel - (rel @ u)[:, None] * u, axis=1).max()
    assert np.isclose(results["metrics"]["end_to_end"], np.linalg.norm(b - a), atol=2e-3)
    assert np.isclose(results["metrics"]["max_deviation"], deviation, atol=2e-3)
    assert results["success"] == bool(np.linalg.norm(b - a) >= 0.36 and deviation <= 0.02)


@pytest.mark.slow
def test_run_rigid_task_end_to_end(tmp_path):
    results, out = _run(tmp_path, TINY_CUP)
    # PlaceCup with the Panda runs perceived by default: only the robot-free imagined video is an oracle
    assert results["privileged"] == ["video_robot_hidden"]
    assert results["conditioning"]["goal"] == "stated relative to the perceived saucer"
    m = results["metrics"]
    assert results["execution"]["grasp_found"]
    within = m["xy_offset"] <= 0.02 and m["tilt"] <= np.deg2rad(10) and m["base_height_error"] <= 0.01
    if results["success"]:
        assert within  # success implies the task's geometric criterion (plus being at rest)
    assert not (out / "video.mp4").exists()
    assert len(list((out / "flows").glob("candidate_*.npz"))) == 1


TINY_BLOCK_SPOT = """
task: PhysflowInsertBlock-v1
robot: spot_arm
seed: 0
camera: {width: 640, height: 480}
flow: {candidates: 1, frame_count: 61, fps: 24.0, track_grid: 24}
rigid: {replan_after_grasp: true, checkpoint_at: 0.75, pose_noise_factor: 2.5, settle_steps: 4}
execution: {video: false}
"""


@pytest.mark.slow
def test_run_closed_loop_rigid_task_end_to_end(tmp_path):
    # Spot's jaw pushes the block (seed 0: ~2 mm): the follow is re-planned after closing; the
    # checkpoint re-plans only for an offset over 1 mm, which this flow may not leave.
    results, out = _run(tmp_path, TINY_BLOCK_SPOT)
    assert results["execution"]["grasp_found"]
    replans = results["execution"]["replanned_after"]
    assert replans[:1] == ["close"] and set(replans) <= {"close", "follow"}
