"""The flow generator's request for a task env's episode: the object, the first frame, the target.

Built from the run's first ``RobotView`` and its ``Perception``: the object's points come from
its grounded mask, the calibration's reference is the observed depth without the robot's own
pixels. The target region (where the selector wants the object to end up) is the observed
object moved to the goal the task states relative to its perceived target
(``physflow.run.goal_rules``; the plush toy: its seen points moved over the perceived bin's
centre; a custom object: at the user's goal position; the towel: its seen points folded about
its perceived midline, ``physflow.run.cloth.folded_target``; the drawer: its seen points pulled
out along its cabinet's perceived front, ``goal_rules.drawer_pull``), for the rope its perceived
shape straightened (RopeToShape: the shape the task states, ``RopeToShapeEnv.placed_shape``);
with the ``selector_goal`` oracle, moved to the true goal (rigid: goal pose; drawer: goal
opening) or the rope's goal particles.
"""

from __future__ import annotations

import numpy as np


def oracle_target(spec, points: np.ndarray):
    """The ``TargetRegion`` of the true goal: ``points`` (M, 3) of the object moved there."""
    from physflow.flow.task_video import true_target

    return true_target(spec, points)


def perceived_target(view, perception, points: np.ndarray):
    """The ``TargetRegion`` of the goal stated relative to the perceived target: the object's
    observed ``points`` (M, 3) moved from its perceived pose to the goal the rule gives for it."""
    from physflow.flow.select import TargetRegion
    from physflow.flow.types import FlowFormatError
    from physflow.run.goal_rules import perceived_pose
    from physflow.tasks import CLOTH_TASK_ID, CUSTOM_DEFORMABLE_TASK_ID, PLUSH_TASK_ID

    parsed = perception.parse(view)
    k = perception.object_cluster(view)
    if k is None:
        raise FlowFormatError(f"no cluster above the table to be the {perception.object_name}")
    if perception.u.TASK_ID == CLOTH_TASK_ID:  # the towel as seen, folded about its perceived midline
        from physflow.run.cloth import folded_target

        return folded_target(view, perception, points)
    if perception.u.TASK_ID in (PLUSH_TASK_ID, CUSTOM_DEFORMABLE_TASK_ID):
        # the object as seen, over the perceived bin's centre or the user's goal position
        centre = np.asarray(perception.target_cluster(view).footprint_centre if perception.u.TASK_ID == PLUSH_TASK_ID
                            else perception.u.goal_xy, float)
        return TargetRegion(points + np.r_[centre - points[:, :2].mean(axis=0), 0.0], radius=0.02)
    if perception.object_kind == "deformable":  # the shape the task states, or the rope's own straightened
        shape = perception.u.placed_shape
        goal = (perceived_rope_goal(parsed.clusters[k], perception.descriptions()[0], parsed.plane.z)
                if shape is None else shape.curve(perception.u.rope_config.count))
        return TargetRegion(goal, radius=0.02)
    if perception.is_part:  # the drawer as seen, pulled out by the stated opening
        from physflow.run.goal_rules import drawer_pull

        return TargetRegion(points + drawer_pull(perception.object_part(view)), radius=0.02)
    start = perceived_pose(parsed.clusters[k], parsed.plane.z)
    move = perception.goal_plan(view, start).goal @ np.linalg.inv(start)
    return TargetRegion(points @ move[:3, :3].T + move[:3, 3], radius=0.02)


def perceived_rope_goal(cluster, description, table_z: float) -> np.ndarray:
    """(M, 3) [m] the goal the rope task states, from the rope's perceived ``cluster``: its
    ``description``'s length straight through the cluster's centroid along its end-to-end
    direction (``physflow.run.goal_rules.rope_goal``), its centre line half its height above
    the table at ``table_z`` [m]."""
    from physflow.flow.object_choice import strand_path
    from physflow.run.goal_rules import rope_goal

    return rope_goal(strand_path(cluster.points), description.size[0], table_z + description.size[2] / 2)


def flow_request(view, perception):
    """The :class:`physflow.flow.generator.FlowRequest` of the episode seen in ``view`` (the
    run's first ``RobotView``), reading only what ``perception``'s oracle switches allow."""
    from physflow.flow.generator import FlowRequest
    from physflow.run.flow_sources import observation_of

    mask = perception.object_mask(view)
    points = view.backproject(mask)
    if perception.truths.use("selector_goal"):
        target = oracle_target(perception.u.task_spec(), points)
    else:
        target = perceived_target(view, perception, points)
    return FlowRequest(
        object_name=perception.object_name, object_kind=perception.object_kind, instruction=perception.instruction,
        reference_depth=view.depth, table_height=perception.table_height(view), reference_valid=~view.robot,
        target=target, object_points=points if len(points) else None, observation=observation_of(view),
    )
