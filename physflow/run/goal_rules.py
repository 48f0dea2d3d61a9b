"""The goal a user states relative to the target object, made a pose from what the camera sees.

"Put the cup on the saucer" is a goal relative to another object: the cup's base centred on the
saucer's top. Each rule here turns such a statement into the object's goal pose and the via
poses on the way, from the *perceived* target (a ``physflow.flow.scene_clusters.Cluster``: its
footprint centre, yaw and top; the mug rack's pose from its points, ``rack_pose``) and the pose
the motion starts from, never from the simulator's goal. The numbers in the rules (lift heights,
a pour's tilt, the peg's height) are the task's statement, the same constants the task's own
goal uses (``physflow.tasks``). Poses are object-frame-to-world (4, 4); an object's frame has its
origin at its base centre, z up (``physflow.tasks.objects``).

``perceived_pose`` is where the camera puts an object: its footprint centre on the table, turned
by its footprint's yaw.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class RigidGoalPlan:
    """goal (4, 4) and via (list of (4, 4)) poses of the object's frame, in order; ``insertion``:
    the path from the last via to the goal threads the object onto something (the mug's ring onto
    the peg: that via is a precise pre-insertion pose, ``physflow.tasks.spec.RigidGoal``)."""

    goal: np.ndarray
    via: list
    insertion: bool = False


def _rz(yaw: float) -> np.ndarray:
    c, s = np.cos(yaw), np.sin(yaw)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def _pose(rotation: np.ndarray, position) -> np.ndarray:
    out = np.eye(4)
    out[:3, :3], out[:3, 3] = rotation, position
    return out


def _yaw(rotation: np.ndarray) -> float:
    return float(np.arctan2(rotation[1, 0], rotation[0, 0]))


def _raised(pose: np.ndarray, dz: float) -> np.ndarray:
    out = pose.copy()
    out[2, 3] += dz
    return out


def perceived_pose(cluster, table_z: float) -> np.ndarray:
    """(4, 4) an object's pose as the camera sees it: footprint centre at the table, footprint yaw."""
    return _pose(_rz(cluster.footprint_yaw), np.r_[cluster.footprint_centre, table_z])


def _place_cup(start, target, table_z):
    from physflow.tasks.place_cup import LIFT

    goal = _pose(start[:3, :3], np.r_[target.footprint_centre, target.top])  # base on the saucer's top
    return RigidGoalPlan(goal, [_raised(start, LIFT), _raised(goal, LIFT)])


def _insert_block(start, target, table_z):
    from physflow.tasks.insert_block import LIFT
    from physflow.tasks.objects import BOARD

    # the square hole repeats every quarter turn: the one nearest the block's yaw
    turns = np.round((_yaw(start[:3, :3]) - target.footprint_yaw) / (np.pi / 2))
    yaw = target.footprint_yaw + turns * np.pi / 2
    rotation = _rz(yaw - _yaw(start[:3, :3])) @ start[:3, :3]
    goal = _pose(rotation, np.r_[target.footprint_centre, table_z])  # through the hole, on the table
    above = BOARD["height"] + LIFT
    return RigidGoalPlan(goal, [_raised(start, above), _raised(goal, above)])


def _water_plant(start, target, table_z):
    from physflow.tasks.objects import CUP, POT
    from physflow.tasks.water_plant import GOAL_TILT, LIP_ABOVE_POT

    pot = target.footprint_centre
    u = pot - start[:2, 3]
    u = np.r_[u / np.linalg.norm(u), 0.0]
    axis = np.cross([0.0, 0.0, 1.0], u)
    tilt = np.cos(GOAL_TILT) * np.eye(3) + np.sin(GOAL_TILT) * np.array(
        [[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]]) \
        + (1 - np.cos(GOAL_TILT)) * np.outer(axis, axis)
    rotation = tilt @ start[:3, :3]
    lip_local = start[:3, :3].T @ (CUP["r_out"] * u) + np.array([0.0, 0.0, CUP["height"]])  # rim towards the pot
    lip = np.r_[pot, table_z + POT["height"] + LIP_ABOVE_POT]
    goal = _pose(rotation, lip - rotation @ lip_local)
    beside = np.r_[pot - u[:2] * (POT["r_out"] + CUP["r_out"] + 0.02), table_z + POT["height"] + 0.04]
    return RigidGoalPlan(goal, [_raised(start, 0.15), _pose(start[:3, :3], beside)])


PLATE_TOP = 0.02  # the rack's base plate's top above the table [m] (physflow.tasks.objects.build_rack)


def rack_pose(target, table_z: float) -> np.ndarray:
    """(4, 4) the mug rack's pose (base centre on the table, its peg along its +y) from its
    perceived ``target`` cluster's points.

    The square base plate (the points below its top) gives the centre and the yaw up to a
    quarter turn (its minimum-area rectangle); the peg (the points at its height, away from the
    post) says which quarter: the rack's +y is the plate's side nearest the peg's direction."""
    from physflow.flow.scene_clusters import footprint
    from physflow.tasks.objects import RACK

    points = np.asarray(target.points, float)
    height = points[:, 2] - table_z
    plate = points[height < PLATE_TOP + 0.01]
    if len(plate) < 20:
        raise ValueError(f"rack_pose: {len(plate)} points on the rack's base plate, too few for its pose")
    centre, _, plate_yaw = footprint(plate)
    tip_z = RACK["peg_z"] + RACK["peg_length"] * np.sin(RACK["peg_tilt"])
    near_peg = (height > RACK["peg_z"] - 0.02) & (height < tip_z + 0.03)
    peg = points[near_peg & (np.linalg.norm(points[:, :2] - centre, axis=1) > RACK["post_radius"] + 0.018)]
    if len(peg) < 10:
        raise ValueError(f"rack_pose: {len(peg)} points on the rack's peg, too few for its direction")
    out = peg[:, :2].mean(axis=0) - centre
    peg_yaw = np.arctan2(out[1], out[0]) - np.pi / 2  # the rack's yaw if the peg lay along its +y
    yaw = plate_yaw + np.round((peg_yaw - plate_yaw) / (np.pi / 2)) * np.pi / 2
    yaw = float((yaw + np.pi) % (2 * np.pi) - np.pi)
    return _pose(_rz(yaw), np.r_[centre, table_z])


def _hang_mug(start, target, table_z):
    # HangMugEnv._goal_pose and _via_poses on the perceived rack's pose
    from physflow.tasks.hang_mug import BEYOND_TIP, PEG_SLOT
    from physflow.tasks.objects import MUG, RACK, mug_handle_centre

    rack = rack_pose(target, table_z)
    rotation = rack[:3, :3]  # upright, the ring's axis (the mug's y) along the peg
    peg0 = rack[:3, 3] + np.array([0.0, 0.0, RACK["peg_z"]])
    direction = rotation @ np.array([0.0, np.cos(RACK["peg_tilt"]), np.sin(RACK["peg_tilt"])])

    def ring_at(centre):
        return _pose(rotation, centre - rotation @ mug_handle_centre())

    drop = MUG["handle_major"] - MUG["handle_minor"] - RACK["peg_radius"]  # the ring's top rests on the peg
    goal = ring_at(peg0 + PEG_SLOT * direction - np.array([0.0, 0.0, drop]))
    clear = table_z + PLATE_TOP + RACK["post_height"] + 0.04  # the mug's base 4 cm over the post's top
    lift = _pose(start[:3, :3], np.r_[start[:2, 3], max(start[2, 3] + 0.30, clear)])
    before_tip = ring_at(peg0 + (RACK["peg_length"] + BEYOND_TIP) * direction + np.array([0.0, 0.0, 0.006]))
    above_tip = _pose(rotation, np.r_[before_tip[:2, 3], max(lift[2, 3], before_tip[2, 3] + 0.06)])
    return RigidGoalPlan(goal, [lift, above_tip, before_tip], insertion=True)


def drawer_pull(front) -> np.ndarray:
    """(3,) [m] "open the drawer": the task's stated opening (``physflow.tasks.open_drawer.
    GOAL_OPENING``) along the perceived cabinet front's outward normal (``front``: a
    ``physflow.flow.front_part.FrontPart``)."""
    from physflow.tasks.open_drawer import GOAL_OPENING

    return GOAL_OPENING * np.asarray(front.normal, float)


RULES = {"PhysflowPlaceCup-v1": _place_cup, "PhysflowInsertBlock-v1": _insert_block,
         "PhysflowWaterPlant-v1": _water_plant, "PhysflowHangMug-v1": _hang_mug}


def rigid_goal(task_id: str, start: np.ndarray, target, table_z: float) -> RigidGoalPlan:
    """The goal and via poses of ``task_id``'s object starting at ``start`` (4, 4), relative to
    the perceived ``target`` cluster on a table at ``table_z`` [m]. KeyError for a task with no rule."""
    if task_id not in RULES:
        raise KeyError(f"rigid_goal: {task_id} states no goal relative to a target (rules: {sorted(RULES)})")
    return RULES[task_id](np.asarray(start, float), target, float(table_z))


def rope_goal(path: np.ndarray, length: float, z: float, spacing: float = 0.004) -> np.ndarray:
    """(M, 3) [m] the rope's goal as the task states it, from its perceived ``path`` (K, 2) [m]
    end to end (``physflow.flow.object_choice.strand_path``): straight, ``length`` [m] long,
    through the path's centroid (by arc length) along its end-to-end direction, at height ``z``
    [m], a point every ``spacing`` [m]."""
    path = np.asarray(path, float)
    step = np.linalg.norm(np.diff(path, axis=0), axis=1)
    centre = ((path[1:] + path[:-1]) / 2 * step[:, None]).sum(axis=0) / max(step.sum(), 1e-9)
    d = path[-1] - path[0]
    u = d / np.linalg.norm(d) if np.linalg.norm(d) > 1e-6 else np.array([1.0, 0.0])
    s = np.linspace(-length / 2, length / 2, int(np.ceil(length / spacing)) + 1)
    return np.c_[centre + s[:, None] * u, np.full(len(s), float(z))]


def perceived_rigid_motions(cfg, perception, view, keyframes=None) -> list:
    """The embedded imaginer's ``CandidateMotion`` list conditioned on the observed frame and the
    goal relative to the perceived target: ``cfg.flow.candidates`` natural variations and the
    requested implausible kinds of the path from the object to the rule's goal (or through the
    user's ``keyframes`` (M, 4, 4)). The path starts at ``perception.render_anchor``, the pose
    the renderer draws the object at in the first frame (the embedded renderer's one read of the
    scene, taken with the observation: what the first frame shows); where it goes comes from
    perception only."""
    from physflow.flow.candidates import rigid_candidates

    start = perception.render_anchor
    if keyframes is not None:
        goal, via, insertion = np.asarray(keyframes[-1], float), [], False
        perception.conditioning = {"frame": "observed", "goal": "the user's keyframes", "keyframes": len(keyframes)}
    else:
        target = perception.target_cluster(view)
        plan = perception.goal_plan(view, start)
        goal, via, insertion = plan.goal, plan.via, plan.insertion
        perception.conditioning = {
            "frame": "observed", "goal": f"stated relative to the perceived {perception.descriptions()[1].name}",
            "target": {"footprint_centre_m": np.round(target.footprint_centre, 4).tolist(),
                       "footprint_size_m": np.round(target.footprint_size, 4).tolist(),
                       "footprint_yaw_rad": round(target.footprint_yaw, 4), "top_m": round(target.top, 4)},
            "goal_position_m": np.round(goal[:3, 3], 4).tolist(), "via_count": len(via)}
    f = cfg.flow
    return rigid_candidates(start, goal, via, f.frame_count, count=f.candidates, implausible=tuple(f.implausible),
                            table_height=perception.table_height(view), keyframes=keyframes,
                            insertion=insertion, seed=cfg.seed)


def perceived_drawer_motions(cfg, perception, view) -> list:
    """The embedded imaginer's drawer openings conditioned on the observed frame and the task's
    statement: from ``perception.render_opening`` (where the renderer draws the drawer in the
    first frame, its one read of the scene) out by the stated opening; the way it slides is the
    renderer's, what the run records of it is the perceived front (``drawer_pull``)."""
    from physflow.flow.candidates import joint_candidates

    front = perception.object_part(view)
    pull = drawer_pull(front)
    perception.conditioning = {
        "frame": "observed", "goal": "the stated opening, out of the perceived cabinet's front",
        "front_centre_m": np.round(front.centre, 4).tolist(), "open_direction": np.round(front.normal, 4).tolist(),
        "opening_m": round(float(np.linalg.norm(pull)), 4)}
    start = perception.render_opening
    f = cfg.flow
    return joint_candidates(start, start + float(np.linalg.norm(pull)), f.frame_count, count=f.candidates,
                            implausible=tuple(f.implausible), seed=cfg.seed)
