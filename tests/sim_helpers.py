"""Shared constructors for the tests (random spring systems, the NumPy reference loop, the volumetric rope env,
Spot holding still in a coupled-object env, its resets in reach and state round trip)."""

from __future__ import annotations

import numpy as np

from physflow.kernels import reference
from physflow.sim import SimParams, SpringMassBuilder


def random_spring_system(seed: int, *, n: int = 40, objects: int = 2, controllers: int = 1, pinned: int = 0):
    """A random system exercising every effect: springs off rest length, controllers, ground hits.

    ``pinned`` > 0 pins that many particles of object 0 nearest object 1 (where the objects
    touch) and the particle nearest controller 0 (held by it). Returns the builder and the
    initial velocities (n, 3); pinned particles get velocities too, which must not move them.
    """
    rng = np.random.default_rng(seed)
    b = SpringMassBuilder()
    per = n // objects
    for o in range(objects):
        pts = rng.uniform([0.0, 0.0, 0.003], [0.06, 0.06, 0.05], size=(per, 3))
        pts[:, 0] += 0.045 * o  # objects overlap a little so particles of different objects meet
        ids = b.add_particles(pts, mass=rng.uniform(0.5, 2.0, per))
        for _ in range(3 * per):
            i, j = rng.choice(ids, 2, replace=False)
            try:
                rest = np.linalg.norm(pts[i - ids[0]] - pts[j - ids[0]]) * rng.uniform(0.8, 1.2)
                b.add_spring(i, j, stiffness=float(rng.uniform(1e2, 3e3)), rest_length=rest)
            except ValueError:
                pass  # duplicate pair drawn again
    controller_at = [rng.uniform([0.0, 0.0, 0.02], [0.1, 0.06, 0.04]) for _ in range(controllers)]
    for at in controller_at:
        cid = b.add_controller(at)
        b.attach_controller(cid, radius=0.05, max_neighbours=5)
    if pinned:
        pts = b.positions()
        first = np.arange(per)
        near_other = first[np.argsort(-pts[first, 0])[:pinned]]
        held = np.argmin(np.linalg.norm(pts - controller_at[0], axis=1))
        b.pin(np.append(near_other, held))
    qd = rng.normal(0.0, 0.3, size=(b.particle_count, 3))
    qd[:, 2] -= 0.8  # moving down: ground contacts within a few ms
    return b, qd


def every_effect_params(**changes) -> SimParams:
    base = dict(dt=5e-5, substeps=100, dashpot_damping=5.0, drag_damping=3.0, spring_Y_min=150.0,
                spring_Y_max=2.5e3, controller_Y=2e3, ground_height=0.0, ground_elasticity=0.5,
                ground_friction=0.3, particle_collision=True, collision_dist=0.02)
    base.update(changes)
    return SimParams(**base)


def reference_run(model, q, qd, controller_qd, control, substeps: int):
    """Run the NumPy reference from (q, qd) for ``substeps``; returns the final (q, qd)."""
    host = model.host_arrays()
    q = q.reshape(-1, 3).astype(np.float64)
    qd = qd.reshape(-1, 3).astype(np.float64)
    cq = model.controller_q.numpy().astype(np.float64)
    cqd = np.asarray(controller_qd, dtype=np.float64).reshape(-1, 3)
    ap = control.attach_particle.numpy()
    ar = control.attach_rest.numpy().astype(np.float64)
    for _ in range(substeps):
        q, qd, cq = reference.step(q, qd, cq, cqd, ap, ar, host, model.params)
    return q, qd


def panda_env(task_id: str, **kwargs):
    """The task env ``task_id`` with the Panda (end-effector deltas, state observations; ``kwargs``
    go to ``gym.make``); a generator for a module fixture: yields the env, closes it after."""
    import gymnasium as gym

    import physflow.tasks.envs  # noqa: F401  (registers the envs)

    e = gym.make(task_id, robot_uids="panda", obs_mode="state", control_mode="pd_ee_delta_pose", **kwargs)
    yield e
    e.close()


def volumetric_rope_env():
    """The rope task env (Panda, end-effector deltas) on the hidden volumetric plant; a generator
    for a module fixture: yields the env, closes it after."""
    yield from panda_env("PhysflowStraightenRope-v1", rope_plant="volumetric")


def spot_held_still(task_id: str, seed: int, check, *, steps: int = 5) -> None:
    """Reset ``task_id`` with Spot (joint control) on ``seed``, hold its joints ``steps`` control
    steps, then call ``check(env.unwrapped)``; the env is closed afterwards."""
    import gymnasium as gym

    import physflow.tasks.envs  # noqa: F401  (registers the envs)

    env = gym.make(task_id, robot_uids="spot_arm", obs_mode="state", control_mode="pd_joint_pos")
    try:
        env.reset(seed=seed)
        hold = env.unwrapped.agent.robot.get_qpos()[0].numpy()
        for _ in range(steps):
            env.step(hold)
        check(env.unwrapped)
    finally:
        env.close()


def coupled_state_round_trips(env, group: str, positions, set_particles, *, steps: int) -> None:
    """Drive a coupled-object env (``pd_ee_delta_pose``) ``steps`` random TCP steps, the gripper
    closed for the first half and open after, then check that ``get_state_dict()[group]`` holds
    the object's positions and that ``set_state`` of the flat state undoes a 5 cm lift made
    with ``set_particles``; ``positions()`` reads the object's (N,3) particles [m]."""
    u = env.unwrapped
    rng = np.random.default_rng(0)
    for step in range(steps):
        move = rng.uniform(-0.5, 0.5, 6) * [1, 1, 1, 0.2, 0.2, 0.2]
        env.step(np.r_[move, 1.0 if step < steps // 2 else -1.0].astype(np.float32))
    flat, nested = u.get_state(), u.get_state_dict()
    before = positions()
    assert group in nested and nested[group]["positions"].shape == (1, before.size)
    set_particles(before + [0, 0, 0.05])
    u.set_state(flat)
    np.testing.assert_allclose(positions(), before, atol=1e-6)


def deformable_resets_in_reach(env, task_id: str, seeds, particle_count: int):
    """Reset ``env`` on each of ``seeds`` and check its ``TaskSpec``: ``task_id``, a deformable
    object of ``particle_count`` segmentation ids, every start and goal particle in
    ``REACH_REGION``, and no success at the start; yields (seed, spec) after each."""
    from physflow.tasks.rope_coupling import REACH_REGION

    low, high = np.asarray(REACH_REGION)
    for seed in seeds:
        env.reset(seed=seed)
        spec = env.unwrapped.task_spec()
        assert spec.task_id == task_id and spec.object_kind == "deformable"
        assert len(spec.segmentation_ids) == particle_count
        for pts in (spec.goal.start_particles, spec.goal.goal_particles):
            assert ((pts[:, :2] >= low) & (pts[:, :2] <= high)).all(), seed
        assert not bool(env.unwrapped.evaluate()["success"][0])
        yield seed, spec
