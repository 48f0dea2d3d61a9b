"""The held object in the collision model: hull points of its cloud, the margins of its follow,
which obstacles each phase sees, and a plan that lifts the object over a tray the flow dips it
into (and, with the object left out of the model, dips it)."""

from dataclasses import replace

import numpy as np
import pytest
from test_rigid_executor import _box_observation

from physflow.flow.types import ObjectFlow
from physflow.plan.rigid.collision import Obstacles, RobotSpheres
from physflow.plan.rigid.executor import RigidExecutor, RigidExecutorSettings
from physflow.plan.rigid.held_object import held_margins, held_object_points, held_object_spheres
from physflow.plan.rigid.phase_obstacles import PhaseObstacles
from physflow.plan.rigid.robot_models import robot_model


def _box_points(half, count, rng):
    pts = rng.uniform(-half, half, size=(count, 3))
    face = rng.integers(0, 3, count)
    pts[np.arange(count), face] = np.where(rng.random(count) < 0.5, -1, 1) * half[face]
    return pts


def test_held_spheres_lie_on_the_hull_and_reach_the_corners():
    rng = np.random.default_rng(0)
    half = np.array([0.025, 0.03, 0.04])
    pose = np.eye(4)
    pose[:3, :3] = np.array([[0.0, -1, 0], [1, 0, 0], [0, 0, 1]])  # the box turned 90 deg about z
    pose[:3, 3] = [0.4, 0.1, 0.04]
    world = _box_points(half, 3000, rng) @ pose[:3, :3].T + pose[:3, 3]
    grasp = np.eye(4)
    grasp[:3, :3] = np.diag([1.0, -1.0, -1.0])
    grasp[:3, 3] = [0.4, 0.1, 0.06]
    spheres = held_object_spheres(held_object_points(world, count=32), grasp, "tcp")
    assert spheres.links == ("tcp",) * 32 and np.all(spheres.radii == 0)
    # Back in the box's frame: every point inside it, each face reached (where a flat obstacle
    # touches first) and every corner within 4 mm of one (the cloud's own are up to 3 mm in).
    local = (grasp[:3, :3] @ spheres.centers.T).T + grasp[:3, 3]
    local = (local - pose[:3, 3]) @ pose[:3, :3]
    assert np.all(np.abs(local) <= half + 1e-9)
    assert np.allclose(local.max(axis=0), half, atol=5e-4) and np.allclose(local.min(axis=0), -half, atol=5e-4)
    corners = np.array([[a, b, c] for a in (-1, 1) for b in (-1, 1) for c in (-1, 1)]) * half
    assert np.linalg.norm(corners[:, None] - local[None], axis=-1).min(axis=1).max() < 0.004
    with pytest.raises(ValueError, match="no volume"):
        held_object_points(np.c_[rng.random((50, 2)), np.zeros(50)])


def test_held_margins_skip_only_the_contact_at_both_ends():
    # A point at the TCP rises off the table (z = 0), passes through a box on the way and comes
    # back down to 3 mm over the table: only the table, at both ends, goes unchecked.
    z = np.r_[np.linspace(0.0, 0.2, 11), np.full(5, 0.2), np.linspace(0.2, 0.003, 11)]
    targets = np.tile(np.eye(4), (len(z), 1, 1))
    targets[:, 2, 3] = z
    targets[:, 0, 3] = np.linspace(0.0, 0.6, len(z))
    obstacles = Obstacles().add_table(0.0).add_box([0.3, 0.0, 0.2], [0.05, 0.05, 0.05])
    point = RobotSpheres(("tcp",), np.zeros((1, 3)), np.zeros(1))
    margins = held_margins(point, targets, obstacles, margin=0.01)[:, 0]  # (T, table / box)
    assert margins.shape == (len(z), 2)
    inside = np.abs(targets[:, 0, 3] - 0.3) <= 0.05
    assert inside.any() and np.all(margins[inside] == 0.01)  # on the way: the full margin
    # z = 0 at the start and 3 mm at the end are the only steps within 1 cm of the table
    assert np.isinf(margins[[0, -1], 0]).all() and np.all(margins[[0, -1], 1] == 0.01)
    assert np.all(margins[1:-1] == 0.01)


def test_phases_drop_the_grasped_box_and_skip_the_goal_for_the_arm_only():
    model = robot_model("panda")
    q = model.rest
    tcp = model.chain.fk(q)[:3, 3]
    obstacles = (Obstacles().add_table(-0.3).add_box(tcp, [0.05, 0.05, 0.05])  # around the grasp
                 .add_box(tcp + [0.0, 0.3, 0.0], [0.05, 0.05, 0.05])  # the goal the follow enters
                 .add_box(tcp + [0.0, -0.3, 0.0], [0.02, 0.02, 0.02]))  # a bystander
    path = np.linspace(tcp, tcp + [0.0, 0.3, 0.0], 20)
    phase = PhaseObstacles.of(obstacles, tcp, path, model.arm_spheres, model.chain, q, 0.01)
    assert len(phase.obstacles.boxes) == 2 and phase.goal.tolist() == [False, True, False]
    follow, approach = phase.follow_margins(7), phase.approach_margins(7)
    assert follow.shape == approach.shape == (7, len(model.arm_spheres), 3)
    assert np.isinf(follow[..., 1]).all() and np.isfinite(approach).all()
    assert np.array_equal(follow[..., [0, 2]], approach[..., [0, 2]])


def _tray_flow(mesh, dip: float, frames_per_leg: int = 6):
    """The box lifted 10 cm, carried 17 cm sideways over a tray, lowered until its bottom is
    ``dip`` [m] into the tray's top (z = 6 cm) and lifted back to 10 cm."""
    keys = np.array([[0, 0, 0], [0, 0, 0.10], [0, 0.17, 0.10], [0, 0.17, 0.06 - dip], [0, 0.17, 0.10]])
    legs = [np.linspace(a, b, frames_per_leg + 1)[1:] for a, b in zip(keys[:-1], keys[1:])]
    path = np.vstack([keys[:1]] + legs)
    pts = mesh.sample(300, return_index=False)
    points = (pts[None] + path[:, None]).astype(np.float32)
    return ObjectFlow(points, np.ones(points.shape[:2], bool), 16.0, "box", "rigid")


def test_plan_lifts_the_held_object_over_a_tray_the_flow_dips_it_into():
    obs, mesh = _box_observation()
    tray_centre, tray_half = np.array([0.0, 0.12, 0.03]), np.array([0.06, 0.05, 0.03])
    obs = replace(obs, obstacles=obs.obstacles + ((tray_centre, tray_half),))
    flow = _tray_flow(mesh, dip=0.002)
    surface = mesh.sample(4000, return_index=False)

    def object_clearance(executor, plan):
        """Min distance [m] of the box's true surface to the tray along the planned follow."""
        inv = np.linalg.inv(plan.grasp.pose)
        out = np.inf
        for q in plan.segment("follow").result.q:
            pose = obs.robot_base @ executor.model.chain.fk(q) @ inv
            e = np.abs(surface @ pose[:3, :3].T + pose[:3, 3] - tray_centre) - tray_half
            out = min(out, (np.linalg.norm(np.maximum(e, 0), axis=1) + np.minimum(e.max(axis=1), 0)).min())
        return out

    modelled = RigidExecutor("panda")
    plan = modelled.plan(obs, flow)
    margin = modelled.settings.held_object_margin
    assert object_clearance(modelled, plan) >= margin - 0.001  # kept the margin over the tray
    follow = plan.segment("follow").result
    assert np.nanmax(follow.position_error) <= modelled.settings.position_tolerance
    ignored = RigidExecutor("panda", RigidExecutorSettings(held_object=False))
    assert object_clearance(ignored, ignored.plan(obs, flow)) < -0.001  # the flow's own dip
