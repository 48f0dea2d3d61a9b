"""physflow's ManiSkill3 task envs: NovaFlow's six tasks, RopeToShape, FoldCloth, PlushToBin and scenes for your own rigid or soft object.

Importing this package is cheap (no ManiSkill); ``import physflow.tasks.envs`` registers every
env with ManiSkill::

    >>> import gymnasium as gym, physflow.tasks.envs
    >>> env = gym.make("PhysflowOpenDrawer-v1", robot_uids="panda", obs_mode="rgb+depth+segmentation")
    >>> obs, _ = env.reset(seed=0); spec = env.unwrapped.task_spec()

``TASK_IDS`` lists NovaFlow's six tasks, RopeToShape, FoldCloth and PlushToBin, ``CUSTOM_TASK_IDS`` the scenes of
your own object, rigid (``CUSTOM_TASK_ID``) or spring-mass (``CUSTOM_DEFORMABLE_TASK_ID``): they need a
``custom_object``, so they run from Python (``physflow.run.custom.run_custom_rigid``, ``run_custom_deformable``).
``ENV_ONLY_TASK_IDS``: envs ``gym.make`` builds that ``physflow run`` cannot run yet, so no config may
name them (none now); ``PLUSH_TASK_ID`` is PlushToBin's, ``CLOTH_TASK_ID`` FoldCloth's, ``OBJECT_TASK_IDS``
those two and the custom spring-mass scene (a coupled object sensed by three depth sensors). Each env accepts
``robot_uids="panda"`` or ``"spot_arm"``; see ``physflow.tasks.spec`` for the ``TaskSpec`` every
env exposes and ``physflow.tasks.camera.read_camera`` for RGB / depth / segmentation / K / pose.

``physflow.tasks.volumetric_rope``, ``physflow.tasks.cloth`` and ``physflow.tasks.plush`` draw the
hidden rope, towel and plush toy plants of a seed (their parameters stay out of ``physflow.plan``'s reach);
``physflow.tasks.rope_sensors`` makes the depth sensors' segmented, noisy, partial clouds of a
particle object.
"""

# registered id -> the module of physflow.tasks whose import registers it
TASK_MODULES = {
    "PhysflowHangMug-v1": "hang_mug",
    "PhysflowInsertBlock-v1": "insert_block",
    "PhysflowPlaceCup-v1": "place_cup",
    "PhysflowWaterPlant-v1": "water_plant",
    "PhysflowOpenDrawer-v1": "open_drawer",
    "PhysflowStraightenRope-v1": "straighten_rope",
    "PhysflowRopeToShape-v1": "rope_to_shape",
    "PhysflowFoldCloth-v1": "fold_cloth",
    "PhysflowPlushToBin-v1": "plush_to_bin",
    "PhysflowCustomRigid-v1": "custom_rigid",
    "PhysflowCustomDeformable-v1": "custom_deformable",
}
CUSTOM_TASK_ID = "PhysflowCustomRigid-v1"
CUSTOM_DEFORMABLE_TASK_ID = "PhysflowCustomDeformable-v1"
# the scenes of a user's own object: they need a Python object, so they run from Python (physflow.run.custom)
CUSTOM_TASK_IDS = (CUSTOM_TASK_ID, CUSTOM_DEFORMABLE_TASK_ID)
# envs without a ``physflow run`` path yet (no executor, flow or config): gym.make only
ENV_ONLY_TASK_IDS: tuple[str, ...] = ()
TASK_IDS = tuple(t for t in TASK_MODULES if t not in CUSTOM_TASK_IDS and t not in ENV_ONLY_TASK_IDS)
ROPE_TASK_ID = "PhysflowStraightenRope-v1"
PLUSH_TASK_ID = "PhysflowPlushToBin-v1"  # a coupled soft toy: its run path is physflow.run.plush
CLOTH_TASK_ID = "PhysflowFoldCloth-v1"  # a coupled towel: physflow.run.plush's path, its fold from physflow.run.cloth
# the coupled spring-mass objects (not the rope) the run senses through three depth sensors
OBJECT_TASK_IDS = (PLUSH_TASK_ID, CLOTH_TASK_ID, CUSTOM_DEFORMABLE_TASK_ID)
SHAPE_TASK_ID = "PhysflowRopeToShape-v1"  # the one task whose goal is a stated shape (goal.shape)
# the tasks of StraightenRope's rope (its plants, its runner path): RopeToShape subclasses it
ROPE_TASK_IDS = (ROPE_TASK_ID, SHAPE_TASK_ID)
# registered id -> TaskSpec.object_kind of its env (each env class's OBJECT_KIND), known without
# importing ManiSkill: a config is checked against it before any env is built
TASK_OBJECT_KINDS = {
    "PhysflowHangMug-v1": "rigid",
    "PhysflowInsertBlock-v1": "rigid",
    "PhysflowPlaceCup-v1": "rigid",
    "PhysflowWaterPlant-v1": "rigid",
    "PhysflowOpenDrawer-v1": "articulated",
    "PhysflowStraightenRope-v1": "deformable",
    "PhysflowRopeToShape-v1": "deformable",
    "PhysflowFoldCloth-v1": "deformable",
    "PhysflowPlushToBin-v1": "deformable",
    "PhysflowCustomRigid-v1": "rigid",
    "PhysflowCustomDeformable-v1": "deformable",
}
