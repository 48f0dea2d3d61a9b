"""The tasks' rigid objects, built in code with procedural textures (no downloaded assets).

Each builder returns a ManiSkill ``Actor``; the actor frame's origin is at the object's base
centre (z = 0 on the surface it stands on), z up. Sizes in m.
"""

from __future__ import annotations

import numpy as np
import sapien

from .scene_assets import (
    add_arc_collision, add_disk_collision, add_revolved_visual, add_ring_collision, cup_profile,
    disk_profile, torus_profile,
)
from .textures import checker_texture, speckle_texture, stripe_texture, textured_material

CUP = dict(r_out=0.034, r_in=0.029, height=0.085, bottom=0.008)
MUG = dict(r_out=0.040, r_in=0.034, height=0.090, bottom=0.008, handle_major=0.026,
           handle_minor=0.006, handle_z=0.048)
SAUCER = dict(radius=0.075, height=0.012)
POT = dict(r_out=0.075, r_in=0.066, height=0.11, bottom=0.01)
BLOCK_HALF = (0.02, 0.02, 0.05)
HOLE_CLEARANCE = 0.003  # per side
BOARD = dict(half=0.10, height=0.05)
RACK = dict(post_radius=0.012, post_height=0.30, peg_radius=0.008, peg_length=0.11, peg_z=0.24,
            peg_tilt=0.26)  # peg tilts up by 15 deg so a hung mug stays on


def _friction(scene, mu: float = 0.9):
    return sapien.physx.PhysxMaterial(static_friction=mu, dynamic_friction=mu, restitution=0.0)


def build_cup(scene, name: str, seed: int, color=(0.15, 0.45, 0.85), water: bool = False):
    """Open cup (hollow: bottom disk + wall ring); ``water`` adds a blue water surface inside."""
    c = CUP
    b = scene.create_actor_builder()
    mat = textured_material(speckle_texture(color, seed))
    add_revolved_visual(b, cup_profile(c["r_out"], c["r_in"], c["height"], c["bottom"]), mat)
    pm = _friction(scene)
    add_disk_collision(b, c["r_out"], 0.0, c["bottom"], physx_material=pm, density=600)
    add_ring_collision(b, 0.5 * (c["r_out"] + c["r_in"]), c["r_out"] - c["r_in"], c["bottom"], c["height"],
                       count=12, physx_material=pm, density=600)
    if water:
        wmat = textured_material(speckle_texture((0.2, 0.5, 0.95), seed + 1, contrast=0.3, dots=40), roughness=0.1)
        add_revolved_visual(b, disk_profile(c["r_in"] - 0.001, 0.05), wmat, pose=sapien.Pose([0, 0, c["bottom"]]))
    b.initial_pose = sapien.Pose([0, 0, 0.2])
    return b.build(name=name)


def build_mug(scene, name: str, seed: int):
    """Mug: cup body plus a half-ring handle on +x whose ring axis is the mug's y axis."""
    m = MUG
    b = scene.create_actor_builder()
    mat = textured_material(speckle_texture((0.85, 0.35, 0.2), seed))
    add_revolved_visual(b, cup_profile(m["r_out"], m["r_in"], m["height"], m["bottom"]), mat)
    pm = _friction(scene)
    add_disk_collision(b, m["r_out"], 0.0, m["bottom"], physx_material=pm, density=600)
    add_ring_collision(b, 0.5 * (m["r_out"] + m["r_in"]), m["r_out"] - m["r_in"], m["bottom"], m["height"],
                       count=12, physx_material=pm, density=600)
    # handle ring centre sits just outside the wall; ring plane = mug xz plane (pose rotates z->y)
    centre = np.array([m["r_out"] + m["handle_major"] - 0.012, 0.0, m["handle_z"]])
    ring_pose = sapien.Pose(centre, [np.cos(np.pi / 4), np.sin(np.pi / 4), 0, 0])
    arc = (-1.9, 1.9)  # rad about the ring centre, 0 = +x (away from the body)
    add_revolved_visual(b, torus_profile(m["handle_major"], m["handle_minor"]), mat, pose=ring_pose,
                        segments=24, angle=arc)
    add_arc_collision(b, m["handle_major"], m["handle_minor"], arc, 8, ring_pose, physx_material=pm, density=600)
    b.initial_pose = sapien.Pose([0, 0, 0.2])
    mug = b.build(name=name)
    for obj in mug._objs:  # a hung mug should settle in seconds, as a real one rubbing on the peg does
        body = obj.find_component_by_type(sapien.physx.PhysxRigidDynamicComponent)
        body.angular_damping = 5.0
    return mug


def mug_handle_centre() -> np.ndarray:
    """Handle ring centre in the mug frame (3,) m; the ring axis is the mug's y axis."""
    m = MUG
    return np.array([m["r_out"] + m["handle_major"] - 0.012, 0.0, m["handle_z"]])


def build_saucer(scene, name: str, seed: int):
    s = SAUCER
    b = scene.create_actor_builder()
    add_revolved_visual(b, disk_profile(s["radius"], s["height"]),
                        textured_material(checker_texture((0.95, 0.93, 0.85), (0.75, 0.2, 0.25), seed, squares=12)))
    add_disk_collision(b, s["radius"], 0.0, s["height"], physx_material=_friction(scene), density=800)
    b.initial_pose = sapien.Pose([0, 0, 0.1])
    return b.build(name=name)


def build_pot(scene, name: str, seed: int):
    """Kinematic (fixed, movable between episodes) plant pot with soil and a plant (spheres) inside."""
    p = POT
    b = scene.create_actor_builder()
    add_revolved_visual(b, cup_profile(p["r_out"], p["r_in"], p["height"], p["bottom"]),
                        textured_material(speckle_texture((0.7, 0.35, 0.2), seed)))
    add_revolved_visual(b, disk_profile(p["r_in"], 0.06),
                        textured_material(speckle_texture((0.3, 0.2, 0.12), seed + 1, dots=300)))
    leaf = textured_material(speckle_texture((0.2, 0.6, 0.2), seed + 2))
    for k, (dx, dy, dz, r) in enumerate([(0.0, 0.0, 0.13, 0.03), (0.025, 0.01, 0.11, 0.022),
                                          (-0.02, -0.02, 0.115, 0.024), (0.0, 0.025, 0.15, 0.018)]):
        b.add_sphere_visual(sapien.Pose([dx, dy, dz]), r, material=leaf)
    add_disk_collision(b, p["r_out"], 0.0, 0.07)
    add_ring_collision(b, 0.5 * (p["r_out"] + p["r_in"]), p["r_out"] - p["r_in"], 0.07, p["height"], count=16)
    b.initial_pose = sapien.Pose([0.2, 0, 0])
    return b.build_kinematic(name=name)


def build_block(scene, name: str, seed: int):
    b = scene.create_actor_builder()
    h = BLOCK_HALF
    b.add_box_collision(sapien.Pose([0, 0, h[2]]), list(h), material=_friction(scene), density=500)
    b.add_box_visual(sapien.Pose([0, 0, h[2]]), list(h),
                     material=textured_material(checker_texture((0.9, 0.75, 0.1), (0.15, 0.3, 0.75), seed, squares=6)))
    b.initial_pose = sapien.Pose([0, 0, 0.2])
    return b.build(name=name)


def build_board(scene, name: str, seed: int):
    """Kinematic (fixed, movable between episodes) board with a square through-hole of side 2*(block half + clearance) at its centre."""
    half, height = BOARD["half"], BOARD["height"]
    hole = BLOCK_HALF[0] + HOLE_CLEARANCE
    mat = textured_material(speckle_texture((0.35, 0.6, 0.4), seed, dots=250))
    b = scene.create_actor_builder()
    side = (half - hole) / 2
    for cx, cy, hx, hy in [(hole + side, 0, side, half), (-hole - side, 0, side, half),
                           (0, hole + side, hole, side), (0, -hole - side, hole, side)]:
        pose = sapien.Pose([cx, cy, height / 2])
        b.add_box_collision(pose, [hx, hy, height / 2])
        b.add_box_visual(pose, [hx, hy, height / 2], material=mat)
    b.initial_pose = sapien.Pose([0.2, 0, 0])
    return b.build_kinematic(name=name)


def peg_frame(rack_pose: sapien.Pose):
    """World (start (3,), unit direction (3,)) of the rack's peg axis; the peg points along rack +y."""
    r = RACK
    start = rack_pose * sapien.Pose([0, 0, r["peg_z"]])
    d_local = np.array([0.0, np.cos(r["peg_tilt"]), np.sin(r["peg_tilt"])])
    return np.asarray(start.p, float), rack_pose.to_transformation_matrix()[:3, :3] @ d_local


def build_rack(scene, name: str, seed: int):
    """Kinematic (fixed, movable between episodes) mug rack: base plate, vertical post, one peg along +y tilted up (with an end knob)."""
    r = RACK
    b = scene.create_actor_builder()
    mat = textured_material(stripe_texture((0.55, 0.4, 0.25), (0.3, 0.2, 0.1), seed, stripes=14))
    b.add_box_collision(sapien.Pose([0, 0, 0.01]), [0.07, 0.07, 0.01])
    b.add_box_visual(sapien.Pose([0, 0, 0.01]), [0.07, 0.07, 0.01], material=mat)
    add_revolved_visual(b, disk_profile(r["post_radius"], r["post_height"]), mat, pose=sapien.Pose([0, 0, 0.02]))
    add_disk_collision(b, r["post_radius"], 0.02, 0.02 + r["post_height"])
    tilt = r["peg_tilt"]
    # peg cylinder: local z -> direction (0, cos t, sin t): rotate about x by -(pi/2 - t)
    ang = -(np.pi / 2 - tilt)
    q = [np.cos(ang / 2), np.sin(ang / 2), 0, 0]
    peg_pose = sapien.Pose([0, 0, r["peg_z"]], q)
    add_revolved_visual(b, disk_profile(r["peg_radius"], r["peg_length"]), mat, pose=peg_pose, segments=24)
    add_disk_collision(b, r["peg_radius"], 0.0, r["peg_length"], pose=peg_pose)
    knob = peg_pose * sapien.Pose([0, 0, r["peg_length"]])
    b.add_sphere_collision(knob, 0.013)
    b.add_sphere_visual(knob, 0.013, material=mat)
    b.initial_pose = sapien.Pose([0.2, 0, 0])
    return b.build_kinematic(name=name)
