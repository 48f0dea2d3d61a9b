"""The embedded video source: imagined object motions rendered in the task's ManiSkill scene.

It stands in for the video model. From the task's :class:`physflow.tasks.spec.TaskSpec` it
builds the object's path to the goal (rigid: lift, carry through the task's via poses, lower
and place; drawer: the joint's motion; rope: the simulated rope pulled into its goal shape by
invisible controller points), renders each candidate from the task's sensor camera with the
robot hidden, and restores the scene afterwards. Natural variations plus, on request,
implausible candidates (see :mod:`physflow.flow.candidates`).
"""

from __future__ import annotations

from typing import Callable, Iterator

import numpy as np

from physflow.flow.candidates import CandidateMotion, joint_candidates, rigid_candidates
from physflow.flow.motion import pose_quat_wxyz
from physflow.flow.types import Observation, RGBDVideo
from physflow.flow.video import VideoCandidate

DEFAULT_FRAME_COUNT = 41  # NovaFlow: 41 frames
DEFAULT_FPS = 16.0


def opencv_intrinsics(k_sapien: np.ndarray) -> np.ndarray:
    """K with OpenCV's pixel-centre convention from SAPIEN's (centres at +0.5)."""
    k = np.array(k_sapien, dtype=np.float64)
    k[:2, 2] -= 0.5
    return k


def translation(offset) -> np.ndarray:
    out = np.eye(4)
    out[:3, 3] = offset
    return out


class ImaginedTaskVideoSource:
    """Renders ``count`` natural and the requested implausible candidate videos of a task env.

    Args:
        env: a physflow ManiSkill task env (wrapped or not), reset to the episode to solve.
        frame_count, fps: video length (NovaFlow: 41 frames at 16 fps).
        count: natural variations. implausible: kinds from ``IMPLAUSIBLE_KINDS``.
        keyframes: (M, 4, 4) object poses that override the generated rigid path.
        seed: seed of the variations.
        motions: a callable returning the ``CandidateMotion`` list to render instead of the
            task's own (e.g. the rope pulled by one end, ``physflow.run.rope_video``).
        show_robot: render the robot too, standing where it stands (a video model conditioned
            on the robot's camera image sees it); False hides it.
        segmentation: hand the renderer's labels on with each video (for label-based grounding);
            False: the videos carry none, like a video model's.
        overlay: called with each rendered video and its motion, returns the video to hand on
            (e.g. a hand painted over the object, ``physflow.flow.video_flaws.paint_hand``).
    """

    def __init__(self, env, *, frame_count: int = DEFAULT_FRAME_COUNT, fps: float = DEFAULT_FPS,
                 count: int = 4, implausible: tuple[str, ...] = (), keyframes=None, seed: int = 0,
                 motions: Callable[[], list[CandidateMotion]] | None = None, show_robot: bool = False,
                 segmentation: bool = True, overlay=None) -> None:
        self.env = getattr(env, "unwrapped", env)
        self.spec = self.env.task_spec()
        self.frame_count, self.fps, self.count = int(frame_count), float(fps), int(count)
        self.implausible, self.keyframes, self.seed = tuple(implausible), keyframes, int(seed)
        self._motions = motions
        self.show_robot, self.segmentation, self.overlay = bool(show_robot), bool(segmentation), overlay

    def motions(self) -> list[CandidateMotion]:
        """The candidate motions to render: natural variations, then the implausible kinds."""
        if self._motions is not None:
            return self._motions()
        spec, goal = self.spec, self.spec.goal
        if spec.object_kind == "rigid":
            return rigid_candidates(goal.start.matrix(), goal.goal.matrix(), [v.matrix() for v in goal.via],
                                    self.frame_count, count=self.count, implausible=self.implausible,
                                    table_height=spec.table_height, keyframes=self.keyframes,
                                    insertion=goal.insertion, seed=self.seed)
        if spec.object_kind == "articulated":
            return joint_candidates(goal.start_opening, goal.goal_opening, self.frame_count, count=self.count,
                                    implausible=self.implausible, seed=self.seed)
        from physflow.flow.rope_motion import rope_candidates

        return rope_candidates(goal.start_particles, goal.goal_particles, self.frame_count, count=self.count,
                               implausible=self.implausible, table_height=spec.table_height,
                               fps=self.fps, seed=self.seed)

    def candidates(self) -> Iterator[VideoCandidate]:
        for motion in self.motions():
            video = self.render(motion)
            if self.overlay is not None:
                video = self.overlay(video, motion)
            yield VideoCandidate(motion.label, video, motion.plausible)

    def render(self, motion: CandidateMotion) -> RGBDVideo:
        """Render one motion from the task's sensor camera (robot hidden unless ``show_robot``);
        the scene is restored."""
        from physflow.tasks.camera import read_camera

        env, spec = self.env, self.spec
        state = env.get_state_dict()
        poses = particles = None
        if motion.object_poses is not None:
            poses = motion.object_poses

            def set_frame(t):
                env.set_object_pose(poses[t][:3, 3], pose_quat_wxyz(poses[t]))
        elif motion.joint_values is not None:
            q = motion.joint_values
            poses = drawer_handle_shifts(env, q)  # the drawer's motion as drawn

            def set_frame(t):
                env.set_drawer_opening(float(q[t]))
        else:
            particles = motion.particles
            draw = getattr(env, "set_object_particles", None) or env.set_rope_particles  # the beads only, or the rope

            def set_frame(t):
                draw(particles[t])
        frames = []
        try:
            env.set_robot_visible(self.show_robot)
            for t in range(self.frame_count):
                set_frame(t)
                frames.append(read_camera(env, spec.camera_name))
        finally:
            env.set_state_dict(state)
            env.set_robot_visible(True)
        first = frames[0]
        return RGBDVideo(
            rgb=np.stack([f.rgb for f in frames]), depth=np.stack([f.depth for f in frames]),
            intrinsics=opencv_intrinsics(first.K), world_to_camera=first.world_to_cam, fps=self.fps,
            segmentation=np.stack([f.segmentation for f in frames]) if self.segmentation else None,
            segment_ids={spec.object_name: tuple(spec.segmentation_ids)} if self.segmentation else {},
            object_poses=poses, particles=particles,
        )


def drawer_handle_shifts(env, openings: np.ndarray) -> np.ndarray:
    """(T, 4, 4) translations: the drawer's handle's shift from the first of ``openings`` (T,)
    [m] at each of them, as the env draws them (the scene is restored)."""
    state = env.get_state_dict()
    try:
        handle = []
        for q in openings:
            env.set_drawer_opening(float(q))
            handle.append(env.handle_position())
    finally:
        env.set_state_dict(state)
    return np.stack([translation(h - handle[0]) for h in handle])


def true_target(spec, points: np.ndarray):
    """The ``TargetRegion`` of the task's true goal (simulator truth): ``points`` (M, 3) [m] of the
    object moved there (rigid: goal pose; drawer: goal opening), or the rope's goal particles."""
    from physflow.flow.select import TargetRegion

    goal = spec.goal
    if spec.object_kind == "rigid":
        move = goal.goal.matrix() @ np.linalg.inv(goal.start.matrix())
        target = points @ move[:3, :3].T + move[:3, 3]
    elif spec.object_kind == "articulated":
        target = points + (goal.goal_opening - goal.start_opening) * np.asarray(goal.open_direction)
    else:
        target = np.asarray(goal.goal_particles)
    return TargetRegion(target, radius=0.02)


def task_request(env, frame=None):
    """A :class:`physflow.flow.generator.FlowRequest` for a task env's current episode.

    ``frame``: the initial observation's ``CameraFrame`` (read from the env if None). The
    target region is the object's observed points moved to the goal (rigid: goal pose; drawer:
    goal opening) or the rope's goal particles; robot pixels are left out of calibration; the
    observation is the frame's image and camera.
    """
    from physflow.flow.generator import FlowRequest
    from physflow.tasks.camera import read_camera

    env = getattr(env, "unwrapped", env)
    spec = env.task_spec()
    if frame is None:
        frame = read_camera(env, spec.camera_name)
    mask = np.isin(frame.segmentation, np.asarray(spec.segmentation_ids))
    points = frame.backproject(mask)
    robot_ids = [i for link in env.agent.robot.links for i in env.link_seg_ids(link)]
    valid = ~np.isin(frame.segmentation, np.asarray(robot_ids, dtype=np.int64))
    return FlowRequest(
        object_name=spec.object_name, object_kind=spec.object_kind, instruction=spec.instruction,
        reference_depth=frame.depth, table_height=spec.table_height, reference_valid=valid,
        target=true_target(spec, points), object_points=points if len(points) else None,
        observation=Observation(frame.rgb, opencv_intrinsics(frame.K), frame.world_to_cam),
    )
