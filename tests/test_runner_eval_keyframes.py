"""`physflow eval` through the CLI, on a config whose imagined motion follows ``goal.keyframes``.

One trial (seed 0) of the cup task with keyframes that swing the cup 8 cm to the side of the
straight start-goal path and 14 cm up: the command exits 0, its tables count the success, and
the flow the robot followed passed through the side keyframe (the task's own path runs straight).
"""

import json

import gymnasium as gym
import numpy as np
import pytest

from physflow.cli import main
from physflow.flow.types import ObjectFlow
from physflow.run.config import load_config
from physflow.run.evaluate import trial_folder

KEYFRAMES_CUP = """
task: PhysflowPlaceCup-v1
robot: panda
seed: 0
camera: {width: 240, height: 180}
goal: {keyframes: cup_keyframes.npy}
flow: {candidates: 1, frame_count: 21, fps: 8.0, track_grid: 16}
execution: {video: false}
"""
SIDE, PEAK = 0.08, 0.14  # [m] the middle keyframe: off the straight path, above the start


def cup_keyframes(seed: int) -> np.ndarray:
    """(5, 4, 4): start, 10 cm above it, the side-and-up middle, 10 cm above the goal, the goal."""
    import physflow.tasks.envs  # noqa: F401  (registers the envs)

    env = gym.make("PhysflowPlaceCup-v1", robot_uids="panda", obs_mode="none", sensor_configs=dict(width=32, height=24))
    try:
        env.reset(seed=seed)
        goal = env.unwrapped.task_spec().goal
        start, end = goal.start.matrix(), goal.goal.matrix()
    finally:
        env.close()
    d = end[:2, 3] - start[:2, 3]
    side = np.array([-d[1], d[0]]) / np.linalg.norm(d)
    keys = np.stack([start, start, start, end, end])
    keys[1, 2, 3] += 0.10
    keys[2, :2, 3] = 0.5 * (start[:2, 3] + end[:2, 3]) + SIDE * side
    keys[2, 2, 3] = start[2, 3] + PEAK
    keys[3, 2, 3] += 0.10
    return keys


@pytest.mark.slow
def test_eval_of_a_keyframed_config_exits_0_and_its_motion_passes_the_keyframes(tmp_path, capsys):
    keys = cup_keyframes(0)
    np.save(tmp_path / "cup_keyframes.npy", keys)  # named relative to the config's folder
    config = tmp_path / "cup.yaml"
    config.write_text(KEYFRAMES_CUP)
    out = tmp_path / "eval"
    assert main(["eval", str(config), "--trials", "1", "--out", str(out), "--no-progress"]) == 0
    text = capsys.readouterr().out
    assert "| PlaceCup | 1/1 (100 %) |" in text, text
    saved = json.loads((out / "summary.json").read_text())
    assert [(t["seed"], t["success"], t["failure_class"]) for t in saved] == [(0, True, None)]
    assert (out / "summary.md").is_file() and (out / "failures.png").stat().st_size > 0
    run = trial_folder(out, load_config(config), 0)
    results = json.loads((run / "results.json").read_text())
    assert results["metrics"]["xy_offset"] <= 0.02
    flow = ObjectFlow.load(next((run / "flows").glob("candidate_*.npz")))
    path = np.array([p[v].mean(axis=0) for p, v in zip(flow.points, flow.visible)])  # tracked points' centre
    a, b = path[0, :2], path[-1, :2]
    u = (b - a) / np.linalg.norm(b - a)
    off_line = (path[:, :2] - a) @ np.array([-u[1], u[0]])  # signed distance from the start-goal line
    side = np.array([-(keys[-1, 1, 3] - keys[0, 1, 3]), keys[-1, 0, 3] - keys[0, 0, 3]])
    towards = np.sign(side @ np.array([-u[1], u[0]]))
    assert (towards * off_line).max() > 0.6 * SIDE  # through the side keyframe
    assert path[:, 2].max() - path[0, 2] > 0.6 * PEAK
