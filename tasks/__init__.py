"""physflow's ManiSkill3 task envs (NovaFlow's six tasks); importing this registers them.

>>> import gymnasium as gym, physflow.tasks
>>> env = gym.make("PhysflowOpenDrawer-v1", robot_uids="panda", obs_mode="rgb+depth+segmentation")
>>> obs, _ = env.reset(seed=0); spec = env.unwrapped.task_spec()

``TASK_IDS`` lists every registered id. Each env accepts ``robot_uids="panda"`` or
``"spot_arm"``; see ``physflow.tasks.spec`` for the ``TaskSpec`` every env exposes and
``physflow.tasks.camera.read_camera`` for RGB / depth / segmentation / K / pose.
"""

import importlib

TASK_IDS = (
    "PhysflowHangMug-v1",
    "PhysflowInsertBlock-v1",
    "PhysflowPlaceCup-v1",
    "PhysflowWaterPlant-v1",
    "PhysflowOpenDrawer-v1",
    "PhysflowStraightenRope-v1",
)
# Modules whose import registers the ids above (mani_skill's @register_env) and the Spot agent.
_TASK_MODULES = ("hang_mug", "insert_block", "place_cup", "water_plant", "open_drawer", "straighten_rope")

for _name in _TASK_MODULES:
    importlib.import_module(f"{__name__}.{_name}")
