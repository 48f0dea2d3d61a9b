"""Simulator truths a run may use, and the record of the ones it did (``results.json`` ``privileged``).

A robot has its camera's RGB-D, its joints, the instruction and what models return; anything
read from the simulator beyond that is an *oracle*. Each truth the run path can read has one
switch under the config's ``oracle:`` section (``physflow.run.config.OracleConfig``); the code
that reads a truth asks :class:`Truths` first::

    if truths.use("grounding"):      # switch on: the truth is read, and recorded
        mask = renderer_mask(...)
    else:                            # switch off: the perceived replacement
        mask = perceived_mask(...)

A truth with no perceived replacement on some path is asked for with :meth:`Truths.require`,
which raises :class:`OracleRequired` (a config error) when its switch is off. The run's
``privileged`` list is :attr:`Truths.used`: the truths actually read, in ``TRUTHS`` order.

What the evaluation reads (``env.evaluate()``, the object's lag behind the flow that tells a
``grasp`` failure from an ``execution`` one) judges the run and is not listed: it changes no
action.
"""

from __future__ import annotations

TRUTHS = {
    "grounding": "the renderer's segmentation of the object: observed frame, every imagined frame, "
                 "the executors' object cloud",
    "robot_hidden": "the robot's camera renders without the robot",
    "video_robot_hidden": "the imagined video renders without the robot: the robot's pixels in the frame the "
                          "video model is given are filled in with what is truly behind them",
    "sensor_depth": "the observed depth is the renderer's exact depth (no sensor noise, holes or quantisation)",
    "video_depth": "the imagined video's depth is its rendered depth times one global factor",
    "video_goal": "the imagined video is conditioned on the true goal (rigid goal and via poses, the "
                  "drawer's goal opening, the rope's goal or start particles)",
    "selector_goal": "the selector's target region is the observed object moved to the true goal",
    "obstacles": "the collision world is the task's true boxes",
    "table_height": "the table's height is the task's, not the observed plane's",
    "handle_pose": "the ee executor grasps the drawer handle at its true position",
    "rope_particles": "the rope's true particles: planning model, imagined pulls, MPC observation",
    "object_particles": "a coupled task's object's true particles (the plush toy, the towel): planning twin, "
                        "imagined motion, MPC observation",
    "object_at_rest": "the final settle lasts until the simulator says the object is at rest",
}


class OracleRequired(ValueError):
    """An oracle switch is off where no perceived replacement exists; names the ``oracle.`` key."""


class Truths:
    """The oracle switches of one run and the truths it has read.

    Args:
        switches: {truth name: allowed}, one entry per name of ``TRUTHS`` (e.g.
            ``resolved_switches(cfg)``).
    """

    def __init__(self, switches: dict) -> None:
        unknown = sorted(set(switches) - set(TRUTHS))
        missing = sorted(set(TRUTHS) - set(switches))
        if unknown or missing:
            raise ValueError(f"Truths: unknown switches {unknown}, missing {missing}; known {list(TRUTHS)}")
        if any(v is None for v in switches.values()):
            raise ValueError("Truths: switches left out (None) must be resolved first (resolved_switches)")
        self.switches = {k: bool(v) for k, v in switches.items()}
        self._used: set[str] = set()

    @classmethod
    def from_config(cls, cfg) -> "Truths":
        """The switches of a ``TaskConfig``'s ``oracle`` section (``resolved_switches``)."""
        return cls(resolved_switches(cfg))

    def use(self, name: str) -> bool:
        """True (and ``name`` recorded as used) if the truth may be read; False: perceive it."""
        if name not in TRUTHS:
            raise KeyError(f"Truths.use: unknown truth {name!r}; known {list(TRUTHS)}")
        if self.switches[name]:
            self._used.add(name)
            return True
        return False

    def require(self, name: str, where: str) -> None:
        """Record ``name`` as used; raise ``OracleRequired`` if its switch is off (``where``: the
        path that has no perceived replacement for it, for the message)."""
        if not self.use(name):
            raise OracleRequired(f"oracle.{name}: {where} has no perceived replacement for it "
                                 f"({TRUTHS[name]}); set oracle.{name}: true")

    @property
    def used(self) -> list[str]:
        """The truths read so far, in ``TRUTHS`` order (``results.json`` ``privileged``)."""
        return [k for k in TRUTHS if k in self._used]


def _perceived_paths() -> dict:
    """truth -> predicate(cfg): whether a run of ``cfg`` with the switch off has a perceived
    replacement for it (or never reads it)."""
    from physflow.run.goal_rules import RULES
    from physflow.run.targets import TASK_OBJECTS, states_objects
    from physflow.tasks import OBJECT_TASK_IDS, ROPE_TASK_IDS

    RIGID = (set(TASK_OBJECTS) - set(ROPE_TASK_IDS)) | {"PhysflowCustomRigid-v1"}

    drawer = "PhysflowOpenDrawer-v1"
    # the perceived bin, the towel's perceived midline, the user's goal position: the goal of their
    # video and their selector
    OBJECTS = OBJECT_TASK_IDS
    return {
        "grounding": lambda cfg: states_objects(cfg.task),  # the task (or user) states its object's size and colour
        "table_height": lambda cfg: True,  # the observed plane (of the run's first view)
        "handle_pose": lambda cfg: not (cfg.task == drawer and cfg.rigid.executor == "ee"),
        # the volumetric plant's state from three depth sensors (physflow.run.rope_sensing)
        "rope_particles": lambda cfg: cfg.task not in ROPE_TASK_IDS or cfg.deformable.plant == "volumetric",
        # the toy's, the towel's state from three depth sensors (physflow.run.object_sensing); no other task reads it
        "object_particles": lambda cfg: True,
        "object_at_rest": lambda cfg: True,  # the released object is given the whole settle time
        "robot_hidden": lambda cfg: True,  # the robot in view, its pixels from its kinematics
        "video_robot_hidden": lambda cfg: True,  # the video shows the robot standing still (tracks suffer)
        "sensor_depth": lambda cfg: True,  # StereoDepthNoise
        "video_depth": lambda cfg: True,  # MonocularDepthModel (flow.calibration: affine removes its errors)
        # the rope's one-end pulls start from its particles (rope_particles: true or perceived), to no goal
        "video_goal": lambda cfg: cfg.task in RULES or (cfg.task in RIGID and cfg.goal.keyframes is not None)
        or (cfg.task in ROPE_TASK_IDS and cfg.flow.rope_motion == "one_end") or cfg.task in OBJECTS
        or cfg.task == drawer,  # the stated opening out of the perceived cabinet's front
        # the goal relative to the perceived target; the rope's: its perceived shape straightened
        "selector_goal": lambda cfg: cfg.task in RULES or cfg.task in ROPE_TASK_IDS or cfg.task in OBJECTS
        or cfg.task == drawer,
        "obstacles": lambda cfg: states_objects(cfg.task) or cfg.task in ROPE_TASK_IDS,  # observed clusters
    }


# (task, robot) -> the truths perceived when the config leaves the switch out: every shipped task
# runs on what a robot has by default, the oracles are ablations (benchmarks/eval_ablation.py).
# Every other switch left out is on: a path that lacks a replacement for one truth of its set
# (RopeToShape or StraightenRope on the chain plant) takes none of the set.
_ALL_RIGID = ("grounding", "robot_hidden", "video_robot_hidden", "sensor_depth", "video_depth", "video_goal",
              "selector_goal", "obstacles", "table_height", "object_at_rest")
_ALL_OBJECT = ("grounding", "robot_hidden", "video_robot_hidden", "sensor_depth", "video_depth", "video_goal",
               "selector_goal", "table_height", "object_particles", "object_at_rest")
_ALL_ROPE = ("grounding", "robot_hidden", "video_robot_hidden", "sensor_depth", "video_depth", "video_goal",
             "selector_goal", "obstacles", "table_height", "object_at_rest", "rope_particles")
PERCEIVED_BY_DEFAULT = {
    # Panda 10/10, Spot 9/10 on seeds 100-109 (eval_place_cup_perceived_summary.json)
    ("PhysflowPlaceCup-v1", "panda"): _ALL_RIGID,
    ("PhysflowPlaceCup-v1", "spot_arm"): _ALL_RIGID,
    # Panda 8/10, Spot 3/10 (the held block seen too little at the checkpoint above the hole)
    # on seeds 100-109 (eval_perceived_summary.json, as the three below)
    ("PhysflowInsertBlock-v1", "panda"): _ALL_RIGID,
    ("PhysflowInsertBlock-v1", "spot_arm"): _ALL_RIGID,
    # the goal on the perceived rack's peg: Panda 7/10, Spot 4/10
    ("PhysflowHangMug-v1", "panda"): _ALL_RIGID,
    ("PhysflowHangMug-v1", "spot_arm"): _ALL_RIGID,
    # the drawer as its cabinet's front: Panda 10/10, Spot 9/10 on seeds 100-109 (eval_drawer_perceived_summary.json)
    ("PhysflowOpenDrawer-v1", "panda"): _ALL_RIGID,
    ("PhysflowOpenDrawer-v1", "spot_arm"): _ALL_RIGID,
    # the pour to the perceived pot: Panda 9/10, Spot 6/10 on seeds 100-109 (eval_water_plant_perceived_summary.json)
    ("PhysflowWaterPlant-v1", "panda"): _ALL_RIGID,
    ("PhysflowWaterPlant-v1", "spot_arm"): _ALL_RIGID,
    # perceived from its first runs: a task added after the oracles were named
    ("PhysflowPlushToBin-v1", "panda"): _ALL_OBJECT,
    ("PhysflowPlushToBin-v1", "spot_arm"): _ALL_OBJECT,
    ("PhysflowFoldCloth-v1", "panda"): _ALL_OBJECT,
    ("PhysflowFoldCloth-v1", "spot_arm"): _ALL_OBJECT,
    ("PhysflowCustomDeformable-v1", "panda"): _ALL_OBJECT,
    ("PhysflowCustomDeformable-v1", "spot_arm"): _ALL_OBJECT,
    # the volumetric plant's rope from three depth sensors, its twin yielding in bending (the
    # configs' plant): Panda 10/10, Spot 8/10 on seeds 100-109 (eval_deformables_summary.json)
    ("PhysflowRopeToShape-v1", "panda"): _ALL_ROPE,
    ("PhysflowRopeToShape-v1", "spot_arm"): _ALL_ROPE,
    # the volumetric plant (the configs'), its state from three depth sensors, the default twin:
    # Panda 4/10, Spot 7/10
    ("PhysflowStraightenRope-v1", "panda"): _ALL_ROPE,
    ("PhysflowStraightenRope-v1", "spot_arm"): _ALL_ROPE,
}


def resolved_switches(cfg) -> dict:
    """{truth: allowed} of ``cfg``: its ``oracle`` section's values, the left-out (None) ones
    from ``PERCEIVED_BY_DEFAULT`` where ``cfg``'s path has a perceived replacement for every
    switch of that measured set, else on (RopeToShape on the chain plant: no sensor renders
    that rope, and the set was measured on the volumetric one)."""
    paths = _perceived_paths()
    perceived = PERCEIVED_BY_DEFAULT.get((cfg.task, cfg.robot), ())
    if not all(paths.get(k, lambda c: False)(cfg) for k in perceived):
        perceived = ()
    return {k: (k not in perceived) if v is None else bool(v) for k, v in cfg.oracle.model_dump().items()}


def unreplaced(cfg) -> list[str]:
    """The ``oracle.`` switches ``cfg`` turns off on a path that has no perceived replacement."""
    paths = _perceived_paths()
    return [name for name, on in resolved_switches(cfg).items()
            if not on and not paths.get(name, lambda c: False)(cfg)]
