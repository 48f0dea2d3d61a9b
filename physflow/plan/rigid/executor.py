"""Rigid and articulated executor (NovaFlow's "Rigid Object Manipulation"):

flow → Kabsch poses T_obj(t) → antipodal grasp T_grasp on the first observation → T_ee(t) =
T_obj(t)·T_grasp → IK → trajectory optimisation, phase by phase:
approach → pre-grasp → grasp → close → follow the flow → release → retreat.
Articulated objects (the drawer) are part-wise rigid: the flow of the moving part is used.
During the follow a rigid object is part of the collision model (``held_object``); which
obstacles each phase is checked against is ``phase_obstacles``'s. ``physflow.run.joint_plan.
execute_plan`` runs a Plan in a task env.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from physflow.plan.rigid.closed_loop import follow_cut
from physflow.plan.rigid.collision import Obstacles, RobotSpheres, signed_distances
from physflow.plan.rigid.grasp import (Grasp, NoGraspError, complete_by_symmetry, estimate_normals,
                                 object_points_from_depth, sample_grasps)
from physflow.plan.rigid.handle import bar_grasps, handle_cloud
from physflow.plan.rigid.held_object import (cloud_box, held_margins, held_object_points, held_object_spheres,
                                             observed_cloud)
from physflow.plan.rigid.ik import IKError, IKSolver
from physflow.plan.rigid.kabsch import DegenerateFlowError, poses_from_flow, resample_poses, translations_from_flow
from physflow.plan.rigid.path_ik import final_ik, path_initialisation, shifted, solve_keeping_base, straight_line
from physflow.plan.rigid.phase_obstacles import PhaseObstacles, margin_check
from physflow.plan.types import ExecutorObservation, Plan, PlanningError, PlanSegment
from physflow.robots import CONTROL_DT
from physflow.plan.rigid.robot_models import RobotModel, robot_model
from physflow.plan.rigid.trajopt import TrajectoryOptimizer, TrajOptWeights


@dataclass(frozen=True)
class RigidExecutorSettings:
    """Phase lengths in control steps of ``control_dt`` [s]; distances [m]; tolerances
    (rotation_tolerance_deg None: the robot model's). Grasp sampling draws
    ``grasp_contact_samples`` contacts and, while none survives, doubles them up to
    ``grasp_resamples`` times (Spot's jaw on a 6 mm mug rim: 0 grasps on 3 of 10 seeds at 200).
    held_object: model a rigid object as spheres on the TCP during the follow, kept
    ``held_object_margin`` [m] clear of the table and obstacles (``held_object``)."""

    control_dt: float = CONTROL_DT
    approach_steps: int = 40
    grasp_steps: int = 20
    settle_steps: int = 10
    close_steps: int = 15
    follow_steps: int = 120
    hold_steps: int = 10
    release_steps: int = 12
    retreat_steps: int = 20
    pre_grasp_distance: float = 0.12
    retreat_distance: float = 0.10
    safety_margin: float = 0.01
    position_tolerance: float = 0.01
    rotation_tolerance_deg: float | None = None
    max_grasps_tried: int = 20
    friction: float = 0.5
    grasp_contact_samples: int = 200
    grasp_resamples: int = 2
    bridge_missing_frames: bool = True
    pose_noise_factor: float | None = None
    pose_hold_rotation_below: float = 0.0
    side_grasp_fallback: bool = False
    more_grasps_fallback: bool = False
    held_object: bool = True
    held_object_margin: float = 0.005
    trajopt_weights: TrajOptWeights = TrajOptWeights()
    seed: int = 0


class RigidExecutor:
    """Plans and executes rigid / articulated manipulation for one robot ("panda", "spot_arm")."""

    def __init__(self, robot_uid: str = "panda", settings: RigidExecutorSettings = RigidExecutorSettings()):
        self.settings = settings
        self.model: RobotModel = robot_model(robot_uid)
        self.ik = IKSolver(self.model.chain)
        self._optimizers: dict = {}

    def _optimizer(self, horizon: int, spheres: RobotSpheres) -> TrajectoryOptimizer:
        key = (horizon, spheres.links, spheres.centers.tobytes())
        if key not in self._optimizers:
            self._optimizers[key] = TrajectoryOptimizer(
                self.model.chain, horizon, dt=self.settings.control_dt, spheres=spheres,
                weights=self.settings.trajopt_weights, safety_margin=self.settings.safety_margin, q_rest=self.model.rest)
        return self._optimizers[key]

    # --- perception ---------------------------------------------------------------------------
    def propose_grasps(self, obs: ExecutorObservation, motion: np.ndarray, approach: np.ndarray | None = None,
                       *, samples: int | None = None, seed: int | None = None) -> list[Grasp]:
        """Grasps on the observed object, best first (world frame); rigid objects: approaching
        along ``approach`` (world, default top-down) preferred; an articulated part: on its
        handle, from the front across the bar (``handle.bar_grasps``). ``samples``, ``seed``:
        contacts drawn and sampling seed (default: the settings')."""
        pts = object_points_from_depth(obs.depth, obs.object_mask, obs.K, obs.cam_to_world)
        pts, nrm = estimate_normals(pts, obs.cam_to_world[:3, 3])
        if obs.object_kind == "articulated":
            shift = motion[-1, :3, 3] - motion[0, :3, 3]
            if np.linalg.norm(shift) < 0.01:
                raise PlanningError("the articulated part's flow moves < 1 cm: no direction to pull in", kind="tracking")
            direction = shift / np.linalg.norm(shift)
            pts, nrm, bar = handle_cloud(pts, nrm, direction)
            preferred = -direction
        else:
            bar, (pts, nrm, _) = None, complete_by_symmetry(pts, nrm)
            preferred = np.array([0.0, 0.0, -1.0]) if approach is None else np.asarray(approach, float)
        st = self.settings
        samples = st.grasp_contact_samples if samples is None else int(samples)
        seed = st.seed if seed is None else int(seed)
        for attempt in range(st.grasp_resamples + 1):
            try:
                grasps = sample_grasps(pts, nrm, self.model.gripper, table_height=obs.table_height,
                                       friction=st.friction, preferred_approach=preferred,
                                       contact_samples=samples * 2**attempt, seed=seed + attempt)
                break
            except NoGraspError:
                if attempt == st.grasp_resamples:
                    raise
        if bar is not None:
            grasps = bar_grasps(grasps, bar, direction, self.model.gripper.approach_axis)
        if not self.model.gripper_symmetric:
            return grasps
        flipped = []
        turn = np.diag([-1.0, -1.0, 1.0, 1.0])  # 180° about the Panda TCP's approach (z) axis
        for g in grasps:
            flipped += [g, Grasp(g.pose @ turn, g.pose_in_object @ turn, g.width, g.score, g.contacts)]
        return flipped

    # --- planning -----------------------------------------------------------------------------
    def plan(self, observation: ExecutorObservation, flow) -> Plan:
        """A Plan following ``flow`` (an ObjectFlow) from ``observation``; raises PlanningError."""
        st, m = self.settings, self.model
        timings = {}
        t0 = time.perf_counter()
        motion = self.object_motion(flow, observation.object_kind)
        timings["kabsch"] = time.perf_counter() - t0
        t0 = time.perf_counter()
        try:
            grasps = self.propose_grasps(observation, motion)
        except NoGraspError as err:
            raise PlanningError(f"no grasp on the observed object: {err}", kind="grasp") from err
        timings["grasp"] = time.perf_counter() - t0

        base_inv = np.linalg.inv(observation.robot_base)
        world_obs = Obstacles()
        for centre, half in observation.obstacles:
            world_obs.add_box(centre, half)
        obstacles = world_obs.transformed(base_inv)
        q_now = m.chain_q(observation.robot_qpos)
        cloud = observed_cloud(observation)
        transit_obs = Obstacles(obstacles.halfspaces, obstacles.boxes + [cloud_box(cloud, base_inv)],
                                obstacles.spheres)
        # A sphere that starts closer than ε to an obstacle (the boxes are conservative AABBs) keeps
        # its start distance as its ε during the approach: it may leave, not go deeper.
        start_d = signed_distances(m.spheres.world(m.chain, q_now), m.spheres.radii, transit_obs)
        start_margins = np.minimum(st.safety_margin, start_d - 1e-3)
        ctx = dict(q_now=q_now, obstacles=obstacles, transit_obs=transit_obs, start_margins=start_margins,
                   base_inv=base_inv, motion=motion, bounds=m.ik_bounds(q_now),
                   held=self._held_points(cloud) if st.held_object and observation.object_kind == "rigid" else None)
        t0 = time.perf_counter()
        reasons = []
        tried = grasps[: 2 * st.max_grasps_tried]
        fallbacks = []  # more grasp candidates, drawn only once all before them failed
        if st.more_grasps_fallback:
            fallbacks.append(lambda: self._more_grasps(observation, motion, tried))
        if st.side_grasp_fallback and observation.object_kind == "rigid":
            fallbacks.append(lambda: self._side_grasps(observation, motion))
        for k, grasp in enumerate(tried):  # (the list may grow while it is walked)
            segments = self._plan_for_grasp(grasp, ctx)
            if isinstance(segments, str):
                reasons.append(f"grasp {k} (score {grasp.score:.2f}): {segments}")
                while k == len(tried) - 1 and fallbacks:
                    tried += fallbacks.pop(0)()[: 2 * st.max_grasps_tried]
                continue
            timings["trajopt"] = time.perf_counter() - t0
            return Plan(m.uid, m.chain.joint_names, segments, grasp, motion, motion @ grasp.pose, timings,
                        context=ctx)
        raise PlanningError(
            f"no feasible plan for the {m.uid} from {len(tried)} grasp candidates; move the object or the "
            "robot closer, or relax the flow. Per grasp: "
            + " | ".join(reasons[:6] if len(reasons) <= 8 else reasons[:4] + ["..."] + reasons[-3:]))

    def object_motion(self, flow, object_kind: str = "rigid") -> np.ndarray:
        """(T, 4, 4) the object's motion from frame 0 as the plan follows it: Kabsch poses of
        ``flow``'s tracks (an ObjectFlow) with these settings' fit; a drawer ("articulated"):
        its tracks' mean displacement. Raises PlanningError (kind "tracking") where the flow
        gives no motion."""
        st = self.settings
        points = np.where(flow.visible[..., None], np.nan_to_num(flow.points), 0.0)
        try:
            # A frame with < 10 % of the usual track count (the block sinking into its hole) gives a
            # pose from a handful of drifting tracks: bridged from its neighbours instead. (Median, not
            # max: a re-seeded flow's count peaks where two generations overlap.)
            counts = flow.visible.sum(axis=1)
            few = max(6, int(0.1 * np.median(counts[counts > 0])))
            fp = poses_from_flow(points, flow.visible, bridge=st.bridge_missing_frames, chain=True, min_points=few,
                                 noise_factor=st.pose_noise_factor, hold_rotation_below=st.pose_hold_rotation_below,
                                 seed=st.seed)
        except DegenerateFlowError as err:
            raise PlanningError(f"object motion cannot be recovered from the flow: {err}", kind="tracking") from err
        # a drawer slides: the mean displacement of its tracks (Kabsch's check of the flow above stays)
        return translations_from_flow(points, flow.visible) if object_kind == "articulated" else fp.poses

    def _more_grasps(self, observation: ExecutorObservation, motion: np.ndarray, tried: list[Grasp]) -> list[Grasp]:
        """Grasps from 4x the contacts (another seed) that are not among ``tried``: a gripper
        that fits the object only a few ways (Spot's jaw on a mug's rim) may find 1-3 grasps at
        the usual count, none of whose follows the arm can reach."""
        st = self.settings
        try:
            grasps = self.propose_grasps(observation, motion, samples=4 * st.grasp_contact_samples, seed=st.seed + 100)
        except NoGraspError:
            return []
        seen = [g.pose for g in tried]
        return [g for g in grasps if all(np.abs(g.pose - p).max() > 1e-6 for p in seen)]

    def _side_grasps(self, observation: ExecutorObservation, motion: np.ndarray) -> list[Grasp]:
        """Grasps approaching horizontally from the robot's base towards the object: a top-down
        grip turned with a pour (100 deg) points the wrist away from the arm, out of reach; a
        side grip turns about its own approach axis instead."""
        pts = object_points_from_depth(observation.depth, observation.object_mask, observation.K,
                                       observation.cam_to_world)
        away = pts.mean(axis=0)[:2] - observation.robot_base[:2, 3]
        try:
            return self.propose_grasps(observation, motion, approach=np.r_[away / np.linalg.norm(away), 0.0])
        except NoGraspError:
            return []

    @staticmethod
    def _held_points(cloud: np.ndarray) -> np.ndarray | None:
        """The held object's hull points (K,3) world, None for a cloud with no volume to model."""
        try:
            return held_object_points(cloud)
        except ValueError:
            return None

    def _solve_ik(self, target: np.ndarray, **kw):
        """IK keeping a mobile base where it stands if the arm alone reaches (``path_ik``)."""
        return solve_keeping_base(self.ik, target, **kw)

    def _plan_for_grasp(self, grasp: Grasp, ctx: dict):
        """The phases for one grasp, or a string saying why it is infeasible."""
        st, m = self.settings, self.model
        q_now, base_inv = ctx["q_now"], ctx["base_inv"]
        lo, hi = ctx["bounds"]
        approach_dir = grasp.pose[:3, :3] @ np.array(m.gripper.approach_axis, float)
        grasp_base = base_inv @ grasp.pose
        pre = shifted(grasp_base, -st.pre_grasp_distance * (base_inv[:3, :3] @ approach_dir))
        ee = base_inv @ resample_poses(ctx["motion"] @ grasp.pose, st.follow_steps)
        held = None if ctx["held"] is None else held_object_spheres(ctx["held"], grasp.pose, m.chain.tip_link)
        phase = PhaseObstacles.of(ctx["obstacles"], grasp_base[:3, 3], np.vstack([ee[:, :3, 3], pre[None, :3, 3]]),
                                  m.arm_spheres, m.chain, q_now, st.safety_margin, held)
        try:
            q_grasp = self._solve_ik(grasp_base, seeds=np.stack([q_now, m.rest]), random_seeds=6, seed=st.seed,
                                    reference=q_now, random_bounds=(lo, hi),
                                    accept=lambda q: phase.free(m.arm_spheres, m.chain, q)).q
            q_pre = self._solve_ik(pre, seeds=q_grasp[None], random_seeds=4, seed=st.seed, reference=q_grasp,
                                  random_bounds=(lo, hi), accept=margin_check(m.spheres, m.chain, ctx["transit_obs"],
                                                                     ctx["start_margins"])).q
        except IKError as err:
            return str(err)
        try:  # the follow's end; its initial trajectory runs through IK solutions along the path
            q_last = self._final_ik(ee, q_grasp, (lo, hi))
        except IKError as err:
            return f"the flow's final end-effector pose is unreachable: {err}"
        after = self._follow_phases(ctx["motion"] @ grasp.pose, q_grasp, q_last, phase, base_inv)
        if isinstance(after, str):
            return after
        ctx["follow"] = phase
        grasp_line = self._optimizer(st.grasp_steps, m.arm_spheres).solve(
            straight_line(pre, ee[0], st.grasp_steps), q_pre, q_end=q_grasp, obstacles=phase.obstacles,
            sphere_margins=phase.approach_margins(st.grasp_steps), q_init=np.linspace(q_pre, q_grasp, st.grasp_steps))
        # Enough transit steps to stay inside the velocity limits with a 2x reserve.
        need = np.max(np.abs(q_pre - q_now) / (m.chain.velocity * st.control_dt))
        n_app = max(st.approach_steps, int(np.ceil(2 * need)))
        approach = self._optimizer(n_app, m.spheres).solve(
            None, q_now, q_end=q_pre, obstacles=ctx["transit_obs"], sphere_margins=ctx["start_margins"])
        bad = [name for name, r in (("approach", approach), ("grasp", grasp_line))
               if r.max_constraint_violation > 1e-3]
        if bad:
            return f"no collision-free, in-limit path for the {', '.join(bad)} phase(s)"
        closed_hold = np.r_[np.zeros(st.settle_steps, bool), np.ones(st.close_steps, bool)]
        return [
            PlanSegment("approach", approach.q, np.zeros(n_app, bool), approach),
            PlanSegment("grasp", grasp_line.q, np.zeros(st.grasp_steps, bool), grasp_line),
            PlanSegment("close", np.tile(q_grasp, (len(closed_hold), 1)), closed_hold),
        ] + after

    def replan_after_grasp(self, plan: Plan, object_shift: np.ndarray) -> Plan:
        """``plan`` with its follow, release and retreat phases planned anew for an object that
        moved by ``object_shift`` (4,4) world while the gripper closed (a fixed jaw pushes it).

        The flow's motion M(t) is of the object's pose before the grasp, so the gripper now
        follows T_ee(t) = M(t) @ shift^-1 @ G (G: the planned grasp) from the commanded grasp
        configuration. The arm's own offset after closing (Spot's TCP sits ~5 mm off its
        target, holding the object) is left out on purpose: it persists in the hand's frame and
        so shifts the commanded and the reached paths alike. Raises PlanningError when the new
        follow is infeasible (the old plan then still stands).
        """
        from dataclasses import replace

        ctx = _follow_context(plan, "replan_after_grasp")
        shift = np.asarray(object_shift, float)
        ee_world = plan.object_poses @ np.linalg.inv(shift) @ plan.grasp.pose
        names = [sg.name for sg in plan.segments]
        q_grasp = plan.segment("close").q[-1]
        q_last = plan.segment("follow_end" if "follow_end" in names else "follow").q[-1]
        grasp = plan.grasp.pose
        phase = ctx["follow"].held_moved(np.linalg.inv(grasp) @ shift @ grasp)
        after = self._follow_phases(ee_world, q_grasp, q_last, phase, ctx["base_inv"],
                                    q_init=plan.segment("follow").result.q)
        if isinstance(after, str):
            raise PlanningError(f"replan_after_grasp: {after}")
        return replace(plan, segments=plan.segments[: names.index("follow")] + after, ee_targets=ee_world,
                       context={**ctx, "follow": phase})

    def replan_rest(self, plan: Plan, object_error: np.ndarray) -> Plan:
        """A split plan (``split_follow``) with "follow_end", release and retreat planned anew
        for an object found ``object_error`` (4,4) world off the flow's pose at the cut: the
        gripper follows error^-1 @ T_ee(t) for the rest, so the object ends where the flow does
        (an in-hand offset the arm's tracking adds). Raises PlanningError when infeasible."""
        from dataclasses import replace

        ctx = _follow_context(plan, "replan_rest")
        cut = follow_cut(plan, self.settings.hold_steps)
        if cut is None:
            raise PlanningError("replan_rest: the plan's follow is not split (see split_follow)")
        head = plan.segment("follow")
        names = [sg.name for sg in plan.segments]
        targets = resample_poses(plan.ee_targets, len(head.result.q))[cut - 1:]
        error = np.asarray(object_error, float)
        phase = ctx["follow"].held_moved(np.linalg.inv(targets[0]) @ error @ targets[0])
        after = self._follow_phases(np.linalg.inv(error) @ targets, head.q[-1], plan.segment("follow_end").q[-1],
                                    phase, ctx["base_inv"], steps=len(targets), q_init=head.result.q[cut - 1:])
        if isinstance(after, str):
            raise PlanningError(f"replan_rest: {after}")
        after[0] = PlanSegment("follow_end", after[0].q[1:], after[0].closed[1:], after[0].result)
        return replace(plan, segments=plan.segments[: names.index("follow_end")] + after,
                       context={**ctx, "follow": phase})

    def _follow_phases(self, ee_world: np.ndarray, q_grasp: np.ndarray, q_last: np.ndarray, phase: PhaseObstacles,
                       base_inv: np.ndarray, steps: int | None = None, q_init: np.ndarray | None = None):
        """The follow, release and retreat segments from the grasp configuration ``q_grasp``
        along the world TCP targets ``ee_world`` (T,4,4) in ``steps`` control steps (default
        ``follow_steps``), or a string saying why infeasible. q_init: the previous plan's follow
        (a re-plan's warm start), used while the horizon is the same."""
        st, m = self.settings, self.model
        # Follow the flow; slow down (longer horizon) where the joint velocity limits bind.
        steps = st.follow_steps if steps is None else int(steps)
        base_steps = steps
        for _ in range(3):
            ee = base_inv @ resample_poses(ee_world, steps)
            opt = self._optimizer(steps, m.arm_spheres)
            held = {} if phase.held is None else dict(attached=phase.held, attached_margins=held_margins(
                phase.held, ee, phase.obstacles, margin=st.held_object_margin))
            terms = dict(obstacles=phase.obstacles, sphere_margins=phase.follow_margins(steps), **held)
            if q_init is not None and len(q_init) == steps:
                init = q_init
            else:  # the cheaper start of NovaFlow's line between the ends and IK along the path
                inits = [np.linspace(q_grasp, q_last, steps), path_initialisation(self._solve_ik, ee, q_grasp, q_last)]
                init = min(inits, key=lambda q: opt.cost(q, opt.problem(ee, q_grasp, q_init=q, **terms)))
            follow = opt.solve(ee, q_grasp, q_init=init, position_tolerance=st.position_tolerance,
                               rotation_tolerance=np.radians(self._rot_tol()), **terms)
            if self._tracks(follow) or follow.max_velocity_ratio <= 1.0 + 1e-3:
                break
            # a huge ratio is a joint-space flip, not a slow flow: cap the horizon (memory, time)
            steps = min(int(np.ceil(steps * max(1.5, follow.max_velocity_ratio))), 4 * base_steps)
        if not self._tracks(follow):
            blocked = f", clearance {follow.min_clearance * 1000:.0f} mm" if follow.min_clearance < -1e-3 else ""
            return (f"the flow's end-effector path is not trackable (max error "
                    f"{np.nanmax(follow.position_error) * 1000:.0f} mm / "
                    f"{np.degrees(np.nanmax(follow.rotation_error)):.0f} deg, status {follow.status}{blocked})")
        end = m.chain.fk(follow.q[-1])
        retreat_dir = end[:3, :3] @ np.array(m.gripper.approach_axis, float)
        retreat = self._optimizer(st.retreat_steps, m.arm_spheres).solve(
            straight_line(end, shifted(end, -st.retreat_distance * retreat_dir), st.retreat_steps), follow.q[-1],
            obstacles=phase.obstacles, sphere_margins=phase.follow_margins(st.retreat_steps),
            q_init=np.tile(follow.q[-1], (st.retreat_steps, 1)))
        if retreat.max_constraint_violation > 1e-3:
            return "no collision-free, in-limit path for the retreat phase(s)"
        return [
            PlanSegment("follow", np.vstack([follow.q, np.tile(follow.q[-1], (st.hold_steps, 1))]),
                        np.ones(steps + st.hold_steps, bool), follow),
            PlanSegment("release", np.tile(follow.q[-1], (st.release_steps, 1)), np.zeros(st.release_steps, bool)),
            PlanSegment("retreat", retreat.q, np.zeros(st.retreat_steps, bool), retreat),
        ]

    def _final_ik(self, ee: np.ndarray, q_grasp: np.ndarray, bounds) -> np.ndarray:
        """The follow's last configuration (``path_ik.final_ik``)."""
        return final_ik(self._solve_ik, ee, q_grasp, bounds, self.settings.seed)

    def _rot_tol(self) -> float:
        """The largest TCP rotation error [deg] of a trackable follow."""
        st = self.settings
        return self.model.rotation_tolerance_deg if st.rotation_tolerance_deg is None else st.rotation_tolerance_deg

    def _tracks(self, result) -> bool:
        st = self.settings
        return (np.nanmax(result.position_error) <= st.position_tolerance
                and np.degrees(np.nanmax(result.rotation_error)) <= self._rot_tol()
                and result.max_limit_violation <= 1e-6 and result.max_velocity_ratio <= 1.0 + 1e-3)


def _follow_context(plan: Plan, caller: str) -> dict:
    """The planning context a re-plan of ``plan``'s follow needs; PlanningError without one."""
    if plan.context is None or "follow" not in plan.context:
        raise PlanningError(f"{caller}: the plan carries no planning context (not from plan())")
    return plan.context
