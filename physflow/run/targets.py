"""What each task states about its object and its target: name, rough size, colour.

This is the knowledge a user gives with the instruction ("the blue cup, about 7 cm wide and
9 cm tall, onto the saucer"): constants of the task's objects (``physflow.tasks.objects``),
never a pose or anything of an episode. Grounding (``physflow.flow.object_choice``) matches the
observed clusters against it. Sizes: footprint long side, short side, height [m]; the rope's,
a ``strand`` (its footprint depends on how it lies): length along it, width, height [m]. The
rope has no target: its goal is a shape of its own. The drawer's target is its cabinet, and the
drawer is found as part of the cabinet's cluster (``PART_OF_TARGET``): the closed drawer and
the cabinet around it are one cluster to DBSCAN.
"""

from __future__ import annotations

import numpy as np

from physflow.flow.object_choice import ObjectDescription
from physflow.tasks.cloth import HALF_COLOURS, ClothGeometry
from physflow.tasks.objects import BLOCK_HALF, BOARD, CUP, MUG, POT, RACK, SAUCER
from physflow.tasks.plush import BIN_COLOUR, PLUSH_COLOUR, Bin, PlushGeometry
from physflow.tasks.rope_coupling import BAND_COLOURS
from physflow.tasks.volumetric_rope import RopeGeometry


def _cup(colour) -> ObjectDescription:
    d = 2 * CUP["r_out"]
    return ObjectDescription("cup", (d, d, CUP["height"]), colour)


def _rope() -> ObjectDescription:
    """The rope as a user would state it: 40 cm long, 1.5 cm thick, in bands of its colours (their mean)."""
    rope = RopeGeometry()
    return ObjectDescription("rope", (rope.length, 2 * rope.radius, 2 * rope.radius),
                             tuple(float(c) for c in np.mean(BAND_COLOURS, axis=0)), shape="strand")


def _plush() -> tuple[ObjectDescription, ObjectDescription]:
    """The toy (its body's footprint, ears to body's bottom tall) and the bin (outer square, wall height)."""
    g, b = PlushGeometry(), Bin((0.0, 0.0))
    side = 2 * (b.inner_half + b.wall_thickness)
    return (ObjectDescription("plush toy", (2 * g.body[0], 2 * g.body[1], g.body[2] + g.ear[2] + g.ear_radius),
                              PLUSH_COLOUR),
            ObjectDescription("bin", (side, side, b.height), BIN_COLOUR))


def _drawer() -> tuple[ObjectDescription, ObjectDescription]:
    """The drawer (its front: panel width, handle's reach out of it, panel height) and its cabinet
    (width, depth, height): the drawer is found as the cabinet's front (``PART_OF_TARGET``)."""
    from physflow.tasks.open_drawer import CAB, CABINET_COLOUR, DRAWER, DRAWER_COLOUR, HANDLE

    reach = HANDLE["standoff"] + HANDLE["radius"] + DRAWER["wall"]
    return (ObjectDescription("drawer", (DRAWER["width"], reach, DRAWER["z1"] - DRAWER["z0"]), DRAWER_COLOUR),
            ObjectDescription("cabinet", (CAB["width"], CAB["depth"], CAB["height"]), CABINET_COLOUR))


def _towel() -> ObjectDescription:
    """The towel: its side twice, two tiles' thickness (particle radii) tall, the mean of its halves' colours."""
    g = ClothGeometry()
    return ObjectDescription("towel", (g.size[0], g.size[1], 2 * g.particle_radius),
                             tuple(float(c) for c in np.mean(HALF_COLOURS, axis=0)))


# task id -> (the object to move, the target it is moved relative to, or None)
TASK_OBJECTS = {
    "PhysflowPlaceCup-v1": (_cup((0.15, 0.45, 0.85)),
                            ObjectDescription("saucer", (2 * SAUCER["radius"],) * 2 + (SAUCER["height"],),
                                              (0.85, 0.57, 0.55))),
    "PhysflowWaterPlant-v1": (_cup((0.9, 0.9, 0.92)),
                              ObjectDescription("pot", (2 * POT["r_out"],) * 2 + (POT["height"] + 0.05,),
                                                (0.6, 0.4, 0.2))),
    "PhysflowInsertBlock-v1": (ObjectDescription("block", (2 * BLOCK_HALF[0], 2 * BLOCK_HALF[1], 2 * BLOCK_HALF[2]),
                                                 (0.52, 0.52, 0.42)),
                               ObjectDescription("board", (2 * BOARD["half"],) * 2 + (BOARD["height"],),
                                                 (0.35, 0.6, 0.4))),
    "PhysflowHangMug-v1": (ObjectDescription("mug", (2 * MUG["r_out"] + MUG["handle_major"], 2 * MUG["r_out"],
                                                     MUG["height"]), (0.85, 0.35, 0.2)),
                           ObjectDescription("rack", (0.2, 0.14, 0.02 + RACK["post_height"]), (0.45, 0.32, 0.2))),
    "PhysflowStraightenRope-v1": (_rope(), None),
    "PhysflowRopeToShape-v1": (_rope(), None),
    "PhysflowPlushToBin-v1": _plush(),
    "PhysflowFoldCloth-v1": (_towel(), None),
    "PhysflowOpenDrawer-v1": _drawer(),
}
# tasks whose object is a part of its target's cluster: the drawer, the cabinet's front
# (``physflow.flow.front_part``), which DBSCAN joins to the cabinet around it
PART_OF_TARGET = {"PhysflowOpenDrawer-v1"}


def custom_objects(env) -> tuple[ObjectDescription, None]:
    """(object, None) of a custom spring-mass object's scene (``CustomDeformableEnv``): what its
    user states, from the object they built: its name, its footprint's long and short side and its
    height at rest (the particles' span and a particle's diameter) [m], its colour; no target."""
    from physflow.run.object_sensing import bounding_rectangle

    pts, radius = env.custom.particles, env.geometry.particle_radius
    _, _, half = bounding_rectangle(pts[:, :2])
    size = (*(2 * half + 2 * radius), np.ptp(pts[:, 2]) + 2 * radius)
    return ObjectDescription(env.custom.name, tuple(float(v) for v in size), tuple(env.colour)), None


def states_objects(task_id: str) -> bool:
    """Whether a run of ``task_id`` knows what its object looks like: the task states it, or the
    user states their own spring-mass object (``custom_objects``)."""
    from physflow.tasks import CUSTOM_DEFORMABLE_TASK_ID

    return task_id in TASK_OBJECTS or task_id == CUSTOM_DEFORMABLE_TASK_ID


def stated_objects(env) -> tuple[ObjectDescription, ObjectDescription | None]:
    """(object, target or None) of ``env``'s scene (the unwrapped task env): ``custom_objects``
    for a custom spring-mass object, else ``task_objects``."""
    from physflow.tasks import CUSTOM_DEFORMABLE_TASK_ID

    return custom_objects(env) if env.TASK_ID == CUSTOM_DEFORMABLE_TASK_ID else task_objects(env.TASK_ID)


def task_objects(task_id: str) -> tuple[ObjectDescription, ObjectDescription | None]:
    """(object, target or None) descriptions of ``task_id``; KeyError for a task that states none."""
    if task_id not in TASK_OBJECTS:
        raise KeyError(f"task_objects: {task_id} states no object description (known: {sorted(TASK_OBJECTS)})")
    return TASK_OBJECTS[task_id]
