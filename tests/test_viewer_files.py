"""Run-folder layout, trajectory files, layer geometry and the view CLI's bad-input handling."""

from __future__ import annotations

import json
import socket
import subprocess
import sys

import numpy as np
import pytest

from physflow.flow.types import ObjectFlow
from physflow.sim import SimParams, Solver, SpringMassBuilder
from physflow.sim.recording import SpringMassTrajectory, TrajectoryFormatError, TrajectoryRecorder, save_state
from physflow.viz.robot_trajectory import RobotTrajectory, RobotTrajectoryFormatError
from physflow.viz.run_files import (
    RunFormatError, ScenePointCloud, candidate_file_name, load_run, load_view_input, write_run,
)
from physflow.viz.scene_layers import FlowLayer, frame_at, line_colors, time_colors


def _sim(frames=4, n=5):
    q = np.cumsum(np.ones((frames, n, 3), np.float32) * 0.01, axis=0)
    springs = np.array([[i, i + 1] for i in range(n - 1)])
    return SpringMassTrajectory(q, springs, fps=20.0, controller_q=q[:, :1] + 0.1, label="chain")


def _robot(urdf="panda.urdf", frames=3):
    pose = np.eye(4)
    pose[:3, 3] = [0.3, 0.0, 0.2]
    return RobotTrajectory("panda", urdf, ("j1", "j2"), np.linspace(0, 1, 2 * frames).reshape(frames, 2), 10.0,
                           base_pose=np.eye(4), ee_waypoints=np.stack([pose, pose]))


def _flow(seed=0, frames=6, k=4):
    rng = np.random.default_rng(seed)
    return ObjectFlow(rng.normal(size=(frames, k, 3)), np.ones((frames, k), bool), 30.0, "rope", "deformable")


def _scene():
    return ScenePointCloud(np.zeros((3, 3), np.float32), np.full((3, 3), 200, np.uint8))


def test_recorder_follows_free_fall_and_round_trips(tmp_path):
    # Two particles joined at rest length fall freely (no drag): z(t) = z0 - g t^2 / 2 at t = frame / fps.
    params = SimParams(dt=1e-3, substeps=10, drag_damping=0.0, gravity=(0.0, 0.0, -9.8))
    b = SpringMassBuilder()
    b.add_particles([[0.0, 0.0, 1.0], [0.05, 0.0, 1.0]])
    b.add_spring(0, 1)
    model = b.finalize("cpu", params=params)
    state, control, solver = model.state(), model.control(), Solver(model)
    rec = TrajectoryRecorder(model, label="pair")
    rec.record(state)
    for _ in range(10):
        solver.simulate(state, control, frames=1)
        rec.record(state)
    traj = rec.trajectory()
    assert traj.fps == pytest.approx(100.0) and traj.frame_count == 11 and traj.spring_count == 1
    t = np.arange(11) / traj.fps
    n = np.arange(11) * params.substeps
    z = traj.particle_q[:, :, 2]
    # Semi-implicit Euler after n substeps of dt: z = z0 - g dt^2 n (n + 1) / 2 ...
    np.testing.assert_allclose(z, np.broadcast_to((1.0 - 9.8 * 1e-6 * n * (n + 1) / 2)[:, None], z.shape), atol=2e-6)
    # ... which is the closed form z0 - g t^2 / 2 within g t dt / 2.
    closed_form = np.broadcast_to((1.0 - 0.5 * 9.8 * t**2)[:, None], z.shape)
    np.testing.assert_allclose(z, closed_form, atol=0.5 * 9.8 * t[-1] * 1e-3)
    loaded = SpringMassTrajectory.load(traj.save(tmp_path / "sim.npz"))
    np.testing.assert_array_equal(loaded.particle_q, traj.particle_q)
    np.testing.assert_array_equal(loaded.spring_indices, [[0, 1]])
    assert loaded.label == "pair" and loaded.controller_q.shape == (11, 0, 3)
    one = SpringMassTrajectory.load(save_state(tmp_path / "state.npz", state))
    np.testing.assert_array_equal(one.particle_q[0], state.positions()[0])
    np.testing.assert_allclose(traj.spring_segments(3), traj.particle_q[3][[[0, 1]]])


@pytest.mark.parametrize("change, message", [
    (dict(particle_q=np.zeros((2, 3))), "particle_q: expected shape"),
    (dict(particle_q=np.full((2, 5, 3), np.nan)), "non-finite"),
    (dict(spring_indices=np.array([[0, 9]])), "outside the 5 particles"),
    (dict(spring_indices=np.array([[2, 2]])), "to itself"),
    (dict(spring_indices=np.array([[0.0, 1.0]])), "integer"),
    (dict(fps=0.0), "fps"),
    (dict(controller_q=np.zeros((3, 1, 3))), "controller_q"),
])
def test_trajectory_rejects_bad_fields(change, message):
    base = dict(particle_q=np.zeros((2, 5, 3)), spring_indices=np.array([[0, 1]]), fps=10.0)
    with pytest.raises(TrajectoryFormatError, match=message):
        SpringMassTrajectory(**{**base, **change})


def test_robot_trajectory_round_trip_and_errors(tmp_path):
    robot = _robot()
    loaded = RobotTrajectory.load(robot.save(tmp_path / "robot.npz"))
    assert loaded.joint_names == ("j1", "j2") and loaded.duration == pytest.approx(0.2)
    np.testing.assert_array_equal(loaded.joint_positions, robot.joint_positions)
    np.testing.assert_array_equal(loaded.ee_waypoints, robot.ee_waypoints)
    assert loaded.resolved_urdf(tmp_path) == tmp_path / "panda.urdf"
    skew = np.eye(4)
    skew[0, 1] = 0.5
    with pytest.raises(RobotTrajectoryFormatError, match="base_pose: pose 0 is not a rigid transform"):
        RobotTrajectory("panda", "x.urdf", ("a",), np.zeros((2, 1)), 10.0, base_pose=skew)
    with pytest.raises(RobotTrajectoryFormatError, match=r"joint_positions: expected shape \(T>=1, 2\)"):
        RobotTrajectory("panda", "x.urdf", ("a", "b"), np.zeros((2, 3)), 10.0)
    with pytest.raises(RobotTrajectoryFormatError, match="duplicates"):
        RobotTrajectory("panda", "x.urdf", ("a", "a"), np.zeros((2, 2)), 10.0)
    with pytest.raises(RobotTrajectoryFormatError, match=r"ee_waypoints: expected shape \(W, 4, 4\)"):
        RobotTrajectory("panda", "x.urdf", ("a",), np.zeros((2, 1)), 10.0, ee_waypoints=np.zeros((4, 4)))
    np.savez(tmp_path / "old.npz", format_version=np.int64(1), robot_name="panda")
    with pytest.raises(RobotTrajectoryFormatError, match="missing keys"):
        RobotTrajectory.load(tmp_path / "old.npz")


def test_write_and_load_run(tmp_path):
    flows = [_flow(0), _flow(1)]
    folder = write_run(tmp_path / "run", results={"task": "demo", "success": True}, scene=_scene(),
                       flows=flows, selected_flow=1, sim=_sim(), robot=_robot())
    assert sorted(p.name for p in (folder / "flows").iterdir()) == [candidate_file_name(0), candidate_file_name(1)]
    run = load_run(folder)
    assert run.title == "demo" and run.selected_flow == 1 and len(run.flows) == 2
    np.testing.assert_array_equal(run.flows[1].points, flows[1].points)
    assert run.results["success"] is True and run.results["layout_version"] == 1
    assert run.duration == pytest.approx(max(5 / 30, 3 / 20, 2 / 10)) and run.max_fps == 30.0
    assert load_view_input(folder / "results.json").title == "demo"
    # Bare files open on their own.
    assert load_view_input(folder / "flows" / candidate_file_name(0)).selected_flow == 0
    assert load_view_input(folder / "sim.npz").sim.particle_count == 5
    assert load_view_input(folder / "robot.npz").robot_folder == folder
    assert load_view_input(folder / "scene.npz").scene.points.shape == (3, 3)
    with pytest.raises(RunFormatError, match="already holds a run"):
        write_run(folder, results={}, scene=_scene())


def test_write_run_checks_before_writing(tmp_path):
    with pytest.raises(RunFormatError, match="selected_flow 2 is outside the 1 flows"):
        write_run(tmp_path / "a", results={}, flows=[_flow()], selected_flow=2)
    with pytest.raises(RunFormatError, match="not JSON-serialisable"):
        write_run(tmp_path / "b", results={"x": object()}, scene=_scene())
    with pytest.raises(RunFormatError, match="expected ObjectFlow"):
        write_run(tmp_path / "c", results={}, flows=[np.zeros(3)])
    assert not any((tmp_path / n).exists() for n in "abc")


def _broken_run(tmp_path, breaker):
    folder = write_run(tmp_path / "run", results={"task": "t"}, scene=_scene(), flows=[_flow(0), _flow(1)],
                       selected_flow=0, sim=_sim())
    breaker(folder)
    return folder


@pytest.mark.parametrize("breaker, message", [
    (lambda f: (f / "results.json").unlink(), "no results.json"),
    (lambda f: (f / "results.json").write_text("{not json"), "not valid JSON"),
    (lambda f: (f / "results.json").write_text("[1, 2]"), "expected a JSON object"),
    (lambda f: (f / "results.json").write_text(json.dumps({"selected_flow": 5})), "selected_flow 5 is outside"),
    (lambda f: (f / "results.json").write_text(json.dumps({"layout_version": 7})), "layout_version 7"),
    (lambda f: (f / "flows" / candidate_file_name(0)).unlink(), "missing candidate_00.npz"),
    (lambda f: (f / "sim.npz").write_bytes(b"garbage"), "sim.npz: not a readable .npz"),
    (lambda f: np.savez(f / "scene.npz", format_version=1, points=np.zeros((2, 3))), r"missing keys \['colors'\]"),
    (lambda f: np.savez(f / "sim.npz", format_version=1, particle_q=np.zeros((2, 3, 3)), fps=10.0,
                        spring_indices=np.array([[0, 7]])), "sim.npz: spring_indices: row 0"),
])
def test_load_run_names_the_bad_file(tmp_path, breaker, message):
    with pytest.raises(RunFormatError, match=message):
        load_run(_broken_run(tmp_path, breaker))


def test_load_view_input_rejects_unknown_files(tmp_path):
    np.savez(tmp_path / "other.npz", weights=np.zeros(3))
    with pytest.raises(RunFormatError, match=r"not a physflow flow, sim, robot or scene file \(keys \['weights'\]\)"):
        load_view_input(tmp_path / "other.npz")
    (tmp_path / "notes.txt").write_text("hi")
    with pytest.raises(RunFormatError, match="expected a run folder or a .npz"):
        load_view_input(tmp_path / "notes.txt")
    with pytest.raises(RunFormatError, match="no such file or folder"):
        load_view_input(tmp_path / "missing.npz")


def test_time_colours_and_frames():
    np.testing.assert_array_equal(time_colors([0.0, 1.0]), [[68, 1, 84], [253, 231, 37]])
    np.testing.assert_array_equal(time_colors([0.125]), [[64, 42, 112]])  # halfway between the first two anchors
    np.testing.assert_array_equal(time_colors([-1.0, 2.0]), time_colors([0.0, 1.0]))
    assert [frame_at(t, 10.0, 5) for t in (-1.0, 0.0, 0.14, 0.16, 0.4, 9.0)] == [0, 0, 1, 2, 4, 4]
    # sRGB -> linear (IEC 61966-2-1): 0 and 255 fixed, mid-grey 128 -> 0.2159 -> 55, the linear toe below 10.
    np.testing.assert_array_equal(line_colors([0, 8, 128, 255]), [0, 1, 55, 255])


def test_track_segments_skip_invisible_frames():
    points = np.arange(4 * 2 * 3, dtype=np.float32).reshape(4, 2, 3)
    visible = np.ones((4, 2), bool)
    visible[2, 1] = False  # track 1 loses frame 2: its segments 1-2 and 2-3 disappear
    segments, colours = FlowLayer.track_segments(points, visible, selected=True)
    assert segments.shape == (4, 2, 3)
    expected = [(0, 0), (0, 1), (1, 0), (2, 0)]  # (first frame, track) of each segment
    np.testing.assert_array_equal(segments[:, 0], [points[t, k] for t, k in expected])
    np.testing.assert_array_equal(segments[:, 1], [points[t + 1, k] for t, k in expected])
    np.testing.assert_array_equal(colours[0, 0], time_colors(0.0))
    np.testing.assert_array_equal(colours[-1, 1], time_colors(1.0))
    _, faded = FlowLayer.track_segments(points, visible, selected=False)
    assert np.ptp(faded.astype(int), axis=-1).max() < np.ptp(colours.astype(int), axis=-1).max()


def test_joint_column_map_on_the_panda():
    from physflow.robots.panda import PANDA_ARM_JOINTS, PANDA_GRIPPER_JOINTS, panda_urdf_path
    from physflow.viz.scene_layers import joint_column_map, load_robot_urdf

    robot = RobotTrajectory("panda", panda_urdf_path(), PANDA_GRIPPER_JOINTS + PANDA_ARM_JOINTS[:6],
                            np.zeros((1, 8)), 10.0)
    urdf = load_robot_urdf(robot, None, meshes="collision")
    columns, unrecorded = joint_column_map(urdf, robot.joint_names)
    # URDF order: 7 arm joints then finger 1 (finger 2 mimics it); joint7 is not recorded.
    np.testing.assert_array_equal(columns, [2, 3, 4, 5, 6, 7, -1, 0])
    assert unrecorded == ("panda_joint7",)
    with pytest.raises(ValueError, match=r"recorded joints \['elbow'\] are not in the URDF"):
        joint_column_map(urdf, ("panda_joint1", "elbow"))


def _free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


def _port_is_free(port: int) -> bool:
    with socket.socket() as sock:
        try:
            sock.bind(("127.0.0.1", port))
        except OSError:
            return False
        return True


@pytest.mark.parametrize("make, message", [
    (lambda tmp: tmp / "nothing_here", "no such file or folder"),
    (lambda tmp: _broken_run(tmp, lambda f: (f / "results.json").write_text("{")), "not valid JSON"),
    (lambda tmp: _robot(urdf=str(tmp / "missing.urdf")).save(tmp / "robot.npz"), "missing.urdf .* does not exist"),
])
def test_view_cli_bad_input_exits_before_serving(tmp_path, capsys, make, message):
    from physflow.viz.cli_view import main

    path = make(tmp_path)
    port = _free_port()
    assert main([str(path), "--port", str(port)]) == 2
    err = capsys.readouterr().err
    assert err.startswith("physflow view: error:") and __import__("re").search(message, err), err
    assert _port_is_free(port)


def test_view_module_entry_point_reports_malformed_file(tmp_path):
    (tmp_path / "flow.npz").write_bytes(b"PK\x03\x04 not really a zip")
    proc = subprocess.run([sys.executable, "-m", "physflow.viz.cli_view", str(tmp_path / "flow.npz")],
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2
    assert "flow.npz: not a readable .npz file" in proc.stderr and "viser" not in proc.stdout
