"""The robot's first look: a pose that keeps its own arm out of its camera's view.

At home the arm stands over the middle of the table (the Panda's "rest": the hand above the
objects), so the camera sees the objects behind it and the imagined video made from that image
moves them behind a still arm. Before its first observation the run moves the arm to a *look
pose* and goes on from there. The look pose is chosen from the robot's kinematics and the
camera's calibration alone, nothing of the scene:

* the candidates are the pose the robot stands in and its retracted arm
  (the arm joints of ``RobotDescription.retract_qpos``) turned about the shoulder's vertical joint
  (``turn_joint``) by each of ``TURNS``;
* a candidate whose straight joint-space path from now lowers the arm (any arm link's origin
  below the lowest one of now, by more than ``LOWER_TOLERANCE``) is left out: a retract that
  only rises meets nothing the robot has not yet seen;
* of the rest, the one whose body covers the smallest share of the camera's image
  (``physflow.run.self_mask.RobotSelfMask``: the URDF's collision meshes projected with K and the
  camera pose); shares within ``TIE`` of the smallest count as equal, and the one nearest in
  joint space to the pose of now is taken.

``results.json`` ``look_pose`` records it (``LookPose.record``). Units: rad, m.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

TURNS = np.deg2rad([-90.0, -60.0, -30.0, 0.0, 30.0, 60.0, 90.0])  # rad of turn_joint for the retract
TIE = 0.005  # share of the image within which two candidates' robot pixels count as equal
LOWER_TOLERANCE = 0.01  # m an arm link's origin may dip below the lowest one at the start
PATH_SAMPLES = 12  # poses checked along each candidate's joint-space path
MOVE_STEPS, SETTLE_STEPS = 40, 10  # control steps (0.05 s) of the move and the hold after it


@dataclass(frozen=True)
class LookPose:
    """The chosen pose: qpos (n,) in ``qpos_joint_names`` order; turn [rad] of the turn joint
    (None: the pose stood in was kept); robot_share / start_share: the share of the camera's
    image the robot covers at the look pose and at the pose it started in; joint_error [rad or
    m]: what the move left (None before it is made)."""

    qpos: np.ndarray
    turn: float | None
    robot_share: float
    start_share: float
    joint_error: float | None = None

    def record(self) -> dict:
        """``results.json`` ``look_pose``."""
        return {"qpos": [round(float(v), 4) for v in self.qpos],
                "turn_deg": None if self.turn is None else round(float(np.rad2deg(self.turn)), 1),
                "robot_share": round(self.robot_share, 4), "start_share": round(self.start_share, 4),
                "joint_error": None if self.joint_error is None else round(self.joint_error, 4)}


class LookPoseChooser:
    """Look poses of one robot (``desc``: its ``RobotDescription``) for a camera."""

    def __init__(self, desc) -> None:
        from physflow.run.self_mask import RobotSelfMask

        self.desc = desc
        self.self_mask = RobotSelfMask(desc.urdf_path, dilate_px=0)
        names = list(desc.qpos_joint_names)
        if desc.turn_joint not in names:
            raise ValueError(f"LookPoseChooser: turn joint {desc.turn_joint!r} is not a joint of {desc.uid}")
        self._turn = names.index(desc.turn_joint)
        urdf = self.self_mask.urdf
        self._arm_links = [urdf.joint_map[j].child for j in desc.arm_joint_names] + [desc.tcp_link]

    def robot_share(self, qpos: np.ndarray, base_pose: np.ndarray, K: np.ndarray, world_to_cam: np.ndarray,
                    shape: tuple[int, int]) -> float:
        """Share of the image (H, W) = ``shape`` the robot's body covers at ``qpos`` (n,)."""
        q = dict(zip(self.desc.qpos_joint_names, np.asarray(qpos, float)))
        return float(self.self_mask.mask(q, base_pose, K, world_to_cam, shape).mean())

    def lowest_arm_point(self, qpos: np.ndarray, base_pose: np.ndarray) -> float:
        """z [m] of the lowest arm link origin (the TCP's included) at ``qpos`` (n,)."""
        urdf = self.self_mask.urdf
        urdf.update_cfg({n: float(v) for n, v in zip(self.desc.qpos_joint_names, qpos)
                         if n in urdf.actuated_joint_names})
        base = np.asarray(base_pose, float)
        z = [(base @ urdf.get_transform(link, collision_geometry=True))[2, 3] for link in self._arm_links]
        return float(min(z))

    def candidates(self, qpos_now: np.ndarray, turns=TURNS) -> list[tuple[float | None, np.ndarray]]:
        """(turn [rad] or None, qpos (n,)) of the pose stood in and, for each turn, the arm
        retracted and turned (base and gripper joints as in ``qpos_now``)."""
        now = np.asarray(qpos_now, float)
        arm = [list(self.desc.qpos_joint_names).index(n) for n in self.desc.arm_joint_names]
        out = [(None, now)]
        for turn in turns:  # the arm retracted; base and gripper stay as they are
            q = now.copy()
            q[arm] = np.asarray(self.desc.retract_qpos, float)[arm]
            q[self._turn] = turn
            out.append((float(turn), q))
        return out

    def rises(self, start: np.ndarray, goal: np.ndarray, base_pose: np.ndarray) -> bool:
        """Whether the straight joint-space path ``start`` -> ``goal`` keeps every arm link
        origin above the lowest one at ``start`` (within ``LOWER_TOLERANCE``)."""
        floor = self.lowest_arm_point(start, base_pose) - LOWER_TOLERANCE
        return all(self.lowest_arm_point(start + s * (goal - start), base_pose) >= floor
                   for s in np.linspace(0.0, 1.0, PATH_SAMPLES)[1:])

    def choose(self, qpos_now: np.ndarray, base_pose: np.ndarray, K: np.ndarray, world_to_cam: np.ndarray,
               shape: tuple[int, int], turns=TURNS) -> LookPose:
        """The ``LookPose`` for the camera (K (3, 3), OpenCV ``world_to_cam`` (4, 4), image
        ``shape`` (H, W)) from the pose ``qpos_now`` (n,), the robot's root at ``base_pose`` (4, 4)."""
        start = np.asarray(qpos_now, float)
        scored = []
        for turn, q in self.candidates(start, turns):
            if turn is not None and not self.rises(start, q, base_pose):
                continue
            scored.append((self.robot_share(q, base_pose, K, world_to_cam, shape), turn, q))
        best = min(share for share, _, _ in scored)
        share, turn, q = min((c for c in scored if c[0] <= best + TIE), key=lambda c: np.linalg.norm(c[2] - start))
        return LookPose(q, turn, share, scored[0][0])


def look_pose_wanted(cfg, truths) -> bool:
    """Whether a run of ``cfg`` (its ``Truths``: ``truths``) takes a look pose: a rigid or
    articulated task with the ``trajopt`` executor, where ``rigid.look_pose`` says so or, left
    out, where the camera sees the robot (``robot_hidden`` off)."""
    from physflow.tasks import TASK_OBJECT_KINDS

    if TASK_OBJECT_KINDS.get(cfg.task, "rigid") == "deformable" or cfg.rigid.executor != "trajopt":
        return False
    return not truths.switches["robot_hidden"] if cfg.rigid.look_pose is None else cfg.rigid.look_pose


def take_look_pose(env) -> LookPose:
    """Choose the env's robot's look pose for its sensor camera (``camera_calibration``: K and
    pose, no image) and move there (``physflow.run.joint_plan.move_joints``, ``pd_joint_pos``)."""
    from physflow.run.joint_plan import move_joints
    from physflow.run.observe import robot_qpos
    from physflow.tasks.camera import camera_calibration

    u = getattr(env, "unwrapped", env)
    K, world_to_cam, shape = camera_calibration(u, u.task_spec().camera_name)
    look = LookPoseChooser(u.robot_description()).choose(robot_qpos(u), u.robot_base_pose().matrix(), K,
                                                          world_to_cam, shape)
    if look.turn is None:
        return look
    error = move_joints(env, look.qpos, steps=MOVE_STEPS, settle_steps=SETTLE_STEPS)
    return LookPose(look.qpos, look.turn, look.robot_share, look.start_share, error)


def first_look(env, cfg, truths) -> dict | None:
    """Move the arm out of the camera's view before the run's first look, where ``cfg`` (its
    ``Truths``: ``truths``) wants it: the look pose (``look_pose_wanted``, ``take_look_pose``)
    or, for PlushToBin and FoldCloth with the robot in view, the gripper up and back
    (``physflow.run.plush.take_look_position``). Returns the ``results.json`` ``look_pose``
    record, or None where the arm stays."""
    from physflow.tasks import OBJECT_TASK_IDS

    if look_pose_wanted(cfg, truths):
        return take_look_pose(env).record()
    if cfg.task in OBJECT_TASK_IDS and not truths.switches["robot_hidden"]:
        from physflow.run.plush import take_look_position

        return take_look_position(env)
    return None
