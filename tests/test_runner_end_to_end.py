"""`physflow run` end to end with small budgets: the rope task, one rigid task, the closed-loop
Spot block insertion and a run from a flow file with the end-effector executor.

The runs are deterministic: each config's seed succeeds, and each test checks what a robot that
never moved would fail (the rope started bent, the cup started far from the saucer, the arm's
joints travelled), besides recomputing the task's criterion from what the run wrote. The run
folder is complete: the viewer's loader reads it and no partial sibling folder is left.
"""

import json
from pathlib import Path

import numpy as np
import pytest

from physflow.cli import main

# the smallest budgets (tests/test_runner_eval_resume.py): too small to straighten the rope
TINY_ROPE = """
task: PhysflowStraightenRope-v1
robot: panda
seed: 1
camera: {width: 160, height: 120}
flow: {candidates: 1, frame_count: 13, fps: 6.0, track_grid: 12}
deformable: {num_samples: 6, iterations: 1, horizon: 2, max_steps: 5, extra_steps: 0}
execution: {video: true, video_size: 64, video_every: 4}
"""

# seed 1 straightens (29 MPC steps; seed 0 ends 3.8 cm off straight with 12)
ROPE = """
task: PhysflowStraightenRope-v1
robot: panda
seed: 1
camera: {width: 320, height: 240}
flow: {candidates: 1, frame_count: 21, fps: 8.0, track_grid: 24}
deformable: {num_samples: 16, iterations: 2, horizon: 3, max_step: 0.05, env_steps_per_mpc_step: 2,
             extra_steps: 4, max_steps: 30, model_stiffness: 3000.0}
execution: {video: true, video_size: 64, video_every: 8}
"""

TINY_CUP = """
task: PhysflowPlaceCup-v1
robot: panda
seed: 0
camera: {width: 240, height: 180}
flow: {candidates: 1, frame_count: 21, fps: 8.0, track_grid: 16}
execution: {video: false}
"""


def _arm_travel(out: Path) -> float:
    """The largest range [rad, or m for Spot's base] a joint other than the gripper's covered in the run."""
    from physflow.viz.robot_trajectory import RobotTrajectory

    robot = RobotTrajectory.load(out / "robot.npz")
    arm = [k for k, name in enumerate(robot.joint_names) if "finger" not in name and "gripper" not in name]
    assert len(arm) >= 7, robot.joint_names
    q = robot.joint_positions[:, arm]
    return float((q.max(axis=0) - q.min(axis=0)).max())


def _flow_centroids(flow) -> np.ndarray:
    """(T, 3) mean of the visible tracked points per frame [m]."""
    return np.array([p[v].mean(axis=0) for p, v in zip(flow.points, flow.visible)])


def _straightness(q: np.ndarray) -> tuple[float, float]:
    """The rope criterion's (end-to-end distance, largest distance from the end-to-end line) [m]."""
    a, b = q[0], q[-1]
    u = (b - a) / np.linalg.norm(b - a)
    rel = q - a
    return float(np.linalg.norm(b - a)), float(np.linalg.norm(rel - (rel @ u)[:, None] * u, axis=1).max())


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
    results, out = _run(tmp_path, ROPE)
    assert results["success"], results["message"]
    assert results["privileged"] == ["grounding", "robot_hidden", "video_robot_hidden", "sensor_depth", "video_depth",
                                     "selector_goal", "table_height", "rope_particles"]
    assert results["execution"]["particles_held"] > 0
    assert results["execution"]["mpc_steps"] >= 10
    assert (out / "video.mp4").stat().st_size > 0
    assert (out / "plots" / "mpc_cost.png").is_file() and (out / "plots" / "tracking_error.png").is_file()
    assert (out / "images" / "candidate_0.png").is_file()
    for module in ("setup", "flow_video", "flow_track", "execute", "total"):
        assert results["seconds"][module] >= 0
    # success is the task's criterion on the rope's final particles (straight within 2 cm, 90 % long),
    # which the rope did not meet when the robot started: it was straightened
    from physflow.sim.recording import SpringMassTrajectory

    q = SpringMassTrajectory.load(out / "sim.npz").particle_q.astype(np.float64)
    length, deviation = _straightness(q[-1])
    assert np.isclose(results["metrics"]["end_to_end"], length, atol=2e-3)
    assert np.isclose(results["metrics"]["max_deviation"], deviation, atol=2e-3)
    assert length >= 0.36 and deviation <= 0.02
    start_length, start_deviation = _straightness(q[0])
    assert start_length < 0.3 and start_deviation > 0.05
    assert _arm_travel(out) > 0.2


@pytest.fixture(scope="module")
def cup_run(tmp_path_factory):
    """The cup run (seed 0), shared with the test that replays its flow from the file."""
    return _run(tmp_path_factory.mktemp("cup"), TINY_CUP)


@pytest.mark.slow
def test_run_rigid_task_end_to_end(cup_run):
    results, out = cup_run
    # PlaceCup with the Panda runs perceived by default: no simulator truth at all
    assert results["privileged"] == []
    assert results["conditioning"]["goal"] == "stated relative to the perceived saucer"
    m = results["metrics"]
    assert results["success"], results["message"]
    assert results["execution"]["grasp_found"]
    assert m["xy_offset"] <= 0.02 and m["tilt"] <= np.deg2rad(10) and m["base_height_error"] <= 0.01
    assert not (out / "video.mp4").exists()
    assert len(list((out / "flows").glob("candidate_*.npz"))) == 1
    # the cup was carried: the flow it followed spans the 23 cm to the saucer, where it now stands
    from physflow.flow.types import ObjectFlow

    path = _flow_centroids(ObjectFlow.load(next((out / "flows").glob("candidate_*.npz"))))
    assert np.linalg.norm(path[-1, :2] - path[0, :2]) > 0.15
    assert path[:, 2].max() - path[0, 2] > 0.08  # lifted over the saucer's rim
    assert _arm_travel(out) > 0.2


FROM_FILE_EE = """
task: PhysflowPlaceCup-v1
robot: panda
seed: 0
camera: {width: 240, height: 180}
flow: {source: file, file: FLOW}
rigid: {executor: ee, steps_per_waypoint: 2, settle_steps: 4}
execution: {video: false}
"""


@pytest.mark.slow
def test_run_from_a_flow_file_with_the_ee_executor(cup_run, tmp_path):
    """``flow.source: file`` replays the cup run's flow (no video, no tracking), executed by the
    end-effector executor (``rigid.executor: ee``) on the same seed."""
    _, cup = cup_run
    flow_file = next((cup / "flows").glob("candidate_*.npz"))
    results, out = _run(tmp_path, FROM_FILE_EE.replace("FLOW", str(flow_file)))
    assert results["success"], results["message"]
    assert results["config"]["rigid"]["executor"] == "ee" and results["config"]["flow"]["source"] == "file"
    assert results["candidates"] == [] and "flow_video" not in results["seconds"]
    assert results["seconds"]["flow_load"] >= 0
    from physflow.flow.types import ObjectFlow

    saved = ObjectFlow.load(next((out / "flows").glob("candidate_*.npz")))
    np.testing.assert_array_equal(saved.points, ObjectFlow.load(flow_file).points)
    assert _arm_travel(out) > 0.2


@pytest.mark.slow
def test_a_flow_file_of_another_format_version_is_refused_naming_it(cup_run, tmp_path):
    import re

    from physflow.flow.types import FlowFormatError
    from physflow.run.config import ConfigError, load_config
    from physflow.run.runner import run_task

    _, cup = cup_run
    with np.load(next((cup / "flows").glob("candidate_*.npz"))) as data:
        arrays = {k: data[k] for k in data.files}
    bad = tmp_path / "future_flow.npz"
    np.savez(bad, **{**arrays, "format_version": np.int64(99)})
    config = tmp_path / "cfg.yaml"
    config.write_text(FROM_FILE_EE.replace("FLOW", str(bad)))
    runs = tmp_path / "runs"
    with pytest.raises((FlowFormatError, ConfigError), match=re.escape(str(bad)) + ".*format_version 99"):
        run_task(load_config(config), out_dir=runs / "one", show_progress=False)
    assert not runs.exists() or list(runs.iterdir()) == []  # nothing written, no partial folder


TINY_BLOCK_SPOT = """
task: PhysflowInsertBlock-v1
robot: spot_arm
seed: 0
camera: {width: 640, height: 480}
flow: {candidates: 1, frame_count: 61, fps: 24.0, track_grid: 24}
rigid: {replan_after_grasp: true, checkpoint_at: 0.75, pose_noise_factor: 2.5}
execution: {video: false}
"""


@pytest.mark.slow
def test_run_closed_loop_rigid_task_end_to_end(tmp_path):
    # Spot's jaw pushes the block (seed 0: ~2 mm): the follow is re-planned after closing; the
    # checkpoint re-plans only for an offset over 1 mm, which this flow may not leave.
    results, out = _run(tmp_path, TINY_BLOCK_SPOT)
    assert results["success"], results["message"]
    assert results["execution"]["grasp_found"]
    replans = results["execution"]["replanned_after"]
    assert replans[:1] == ["close"] and set(replans) <= {"close", "follow"}
    assert _arm_travel(out) > 0.2
