"""A module-scoped autouse fixture for test modules that make many ManiSkill envs.

Import it into a test module (``from render_device import render_device_keeper``): one env stays
alive for the module, so SAPIEN reuses its render device and compiled shaders for every env made
there instead of rebuilding them (~20 s on lavapipe) per env.
"""

import gymnasium as gym
import pytest


@pytest.fixture(scope="module", autouse=True)
def render_device_keeper():
    env = gym.make("PhysflowPlaceCup-v1", robot_uids="panda", obs_mode="state", sensor_configs=dict(width=32, height=24))
    yield env
    env.close()
