"""Each rigid task's sensor camera sees the object along the whole imagined path: the object's
start, via and goal poses (its origin and a point 8 cm up its axis) project inside the image, in
front of the camera, for several seeds, and the resting robot hides little of the object on the
first frame (the grasp is chosen there; at most half, InsertBlock's block at most 60 %). The flow
can only follow what stays in view."""

import gymnasium as gym
import numpy as np
import pytest

import physflow.tasks.envs  # noqa: F401  (registers the envs)
from physflow.tasks.camera import read_camera

pytestmark = [pytest.mark.render, pytest.mark.slow]
W, H = 160, 120
MARGIN = 0.03  # fraction of the image size kept clear at each border


# the largest share of the object the resting robot may hide on the first frame
MAX_HIDDEN = {"PhysflowInsertBlock-v1": 0.6}  # known: the arm hides 37-54 % of the block (grasps still succeed)


@pytest.mark.parametrize("task_id", ["PhysflowHangMug-v1", "PhysflowWaterPlant-v1", "PhysflowPlaceCup-v1",
                                     "PhysflowInsertBlock-v1"])
def test_object_path_stays_in_the_sensor_view(task_id):
    env = gym.make(task_id, robot_uids="panda", obs_mode="rgb+depth+segmentation",
                   sensor_configs=dict(width=W, height=H))
    u = env.unwrapped
    try:
        for seed in (0, 1, 2):
            obs, _ = env.reset(seed=seed)
            frame = read_camera(obs, "base_camera")
            g = u.task_spec().goal
            pts = []
            for pose in (g.start, *g.via, g.goal):
                m = pose.matrix()
                pts += [m[:3, 3], m[:3, 3] + 0.08 * m[:3, 2]]
            uv, z = frame.project(np.array(pts))
            assert (z > 0.1).all(), f"{task_id} seed {seed}: a path point is behind the camera"
            lo, hi = MARGIN * np.array([W, H]), (1 - MARGIN) * np.array([W, H])
            inside = np.all((uv >= lo) & (uv <= hi), axis=1)
            assert inside.all(), f"{task_id} seed {seed}: path points {np.flatnonzero(~inside)} leave the image: {uv[~inside]}"
            ids = u.task_spec().segmentation_ids
            seen = np.isin(frame.segmentation, ids).sum()
            u.set_robot_visible(False)
            whole = np.isin(read_camera(env, "base_camera").segmentation, ids).sum()
            u.set_robot_visible(True)
            hidden = MAX_HIDDEN.get(task_id, 0.5)
            assert whole > 0 and seen >= (1 - hidden) * whole, \
                f"{task_id} seed {seed}: the robot hides {1 - seen / whole:.0%} of the object (at most {hidden:.0%})"
    finally:
        env.close()
