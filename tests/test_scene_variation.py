"""Variation across seeds: the sensor camera moves by at most 2 cm per axis and turns by at most
2 deg, the light changes, the same seed gives the same scene, and the objects stay the seed's."""

import gymnasium as gym
import numpy as np
import pytest

import physflow.tasks.envs  # noqa: F401
from physflow.tasks.camera import read_camera

pytestmark = [pytest.mark.render, pytest.mark.slow]


def test_camera_and_light_vary_with_the_seed_only():
    kw = dict(robot_uids="panda", obs_mode="rgb+depth+segmentation", sensor_configs=dict(width=96, height=72))
    varied, plain = gym.make("PhysflowPlaceCup-v1", scene_variation=True, **kw), gym.make("PhysflowPlaceCup-v1", **kw)
    try:
        seen = {}
        for seed in (3, 4, 3):
            varied.reset(seed=seed), plain.reset(seed=seed)
            a, b = read_camera(varied), read_camera(plain)
            shift = a.cam_to_world[:3, 3] - b.cam_to_world[:3, 3]
            turn = a.cam_to_world[:3, :3].T @ b.cam_to_world[:3, :3]
            angle = np.degrees(np.arccos(np.clip((np.trace(turn) - 1) / 2, -1, 1)))
            assert np.abs(shift).max() <= 0.02 + 1e-6 and angle <= 2.0 + 1e-3 and np.linalg.norm(shift) > 1e-4
            assert np.allclose(varied.unwrapped.object_pose_np().position, plain.unwrapped.object_pose_np().position)
            if seed in seen:
                assert np.allclose(seen[seed][0], a.cam_to_world) and np.array_equal(seen[seed][1], a.rgb)
            seen[seed] = (a.cam_to_world, a.rgb)
        assert not np.allclose(seen[3][0], seen[4][0])
        assert not np.array_equal(seen[3][1], seen[4][1])
    finally:
        varied.close(), plain.close()
