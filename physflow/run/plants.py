"""Driving a ManiSkill task robot by its TCP, and the rope task as a ``RopePlant``.

``TcpDriver`` moves the TCP of the Panda or Spot (control mode ``"pd_ee_delta_pose"``) to world
poses in closed loop: each control step commands a bounded position change toward the target
and a proportional rotation correction. The rotation action's sign convention differs between
controllers (the Panda's rotates the TCP opposite to the world axis), so it is measured once by
a tiny test rotation instead of assumed.

``ManiSkillRopePlant`` implements ``physflow.plan.deformable.executor.RopePlant`` on
``PhysflowStraightenRope-v1``: ``observe`` reads the env's spring-mass rope particles (or, given
a ``physflow.run.rope_sensing.PerceivedRope``, the rope's centreline estimated from three depth
sensors: then no method reads the plant's particles) and the actual pinch point of the gripper (the env's ``grip_matrix()``: the TCP for the Panda, 3 cm
beyond it between Spot's jaw tips), which is the "TCP" the MPC plans; ``grasp_at`` descends
onto the rope and closes the gripper (the env attaches the particles near the pinch point; the
physx chain's capsules are held by the fingers' contacts);
``apply`` moves the TCP target by one MPC action over ``env_steps`` control steps. Units: m,
rad; poses are (4,4) world transforms.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from physflow.plan.rigid.ee import top_down_rotation
from physflow.run.observe import robot_qpos, tcp_pose

POS_SCALE = 0.1  # pd_ee_delta_pose: action 1 = 0.1 m / 0.1 rad (both robots)
TURN_PER_STEP = 0.05  # rad a turn is given per control step in a pull (half the controller's most)


class TcpDriver:
    """Closed-loop TCP pose control of a physflow task env in ``pd_ee_delta_pose`` mode.

    Args:
        env: the gym env (wrapped); its robot is "panda" or "spot_arm".
        max_step: largest TCP target motion per control step [m].
        on_step: called with the env after every control step (video frames, logs).
        open_target: the Panda's open-gripper command in [-1, 1] (1: fully open, 8 cm).
        half_turn_symmetric: treat the Panda hand's half turn about its approach axis as the
            same grasp (False where the held object's direction matters).
    """

    def __init__(self, env, *, max_step: float = 0.025, on_step=None, open_target: float = 1.0,
                 half_turn_symmetric: bool = True) -> None:
        self.env, self.u = env, env.unwrapped
        if self.u.control_mode != "pd_ee_delta_pose":
            raise ValueError(f"TcpDriver needs control_mode='pd_ee_delta_pose', env has {self.u.control_mode!r}")
        self.desc = self.u.robot_description()
        self.uid = self.u.robot_uids
        self.max_step, self.on_step = float(max_step), on_step
        self.closed = False
        self.info: dict = {}
        self.steps = 0
        self.rot_sign = 0.0  # measured on first use
        self.open_target, self.half_turn_symmetric = float(open_target), bool(half_turn_symmetric)

    # -- reading ---------------------------------------------------------------------------
    def tcp(self) -> np.ndarray:
        """(4,4) actual TCP pose."""
        return tcp_pose(self.u)

    def gripper_opening(self) -> float:
        """Mean gripper joint value now (the robot's units: m per finger or rad)."""
        q = robot_qpos(self.u)
        return float(q[len(self.desc.qpos_joint_names) - len(self.desc.gripper_joint_names):].mean())

    # -- commanding ------------------------------------------------------------------------
    def _gripper_value(self) -> float:
        if self.uid == "panda":  # normalised [-1, 1] target
            return -1.0 if self.closed else self.open_target
        return self.desc.gripper_closed if self.closed else self.desc.gripper_open

    def _raw_step(self, arm: np.ndarray) -> None:
        action = np.r_[arm, self._gripper_value()]
        if self.uid == "spot_arm":
            action = np.r_[action, np.zeros(3)]  # hold the base
        _, _, _, _, self.info = self.env.step(action.astype(np.float32))
        self.steps += 1
        if self.on_step is not None:
            self.on_step(self.env)

    def _measure_rotation_sign(self) -> None:
        before = self.tcp()[:3, :3]
        self._raw_step(np.r_[0, 0, 0, 0, 0, 0.3])
        after = self.tcp()[:3, :3]
        turned = Rotation.from_matrix(after @ before.T).as_rotvec()[2]
        self.rot_sign = 1.0 if turned >= 0 else -1.0

    def step_toward(self, position, rotation) -> None:
        """One control step toward ``position`` (3,) [m] and ``rotation`` (3,3)."""
        if self.rot_sign == 0.0:
            self._measure_rotation_sign()
        cur = self.tcp()
        dp = np.asarray(position, float) - cur[:3, 3]
        dp = dp * min(1.0, self.max_step / max(np.linalg.norm(dp), 1e-9))
        target = Rotation.from_matrix(rotation)
        err = (target * Rotation.from_matrix(cur[:3, :3]).inv()).as_rotvec()
        if self.uid == "panda" and self.half_turn_symmetric and np.linalg.norm(err) > np.pi / 2:
            # the Panda hand is symmetric under a half turn
            target = target * Rotation.from_rotvec([0, 0, np.pi])
            err = (target * Rotation.from_matrix(cur[:3, :3]).inv()).as_rotvec()
        rot = np.clip(self.rot_sign * err / POS_SCALE, -1, 1)
        self._raw_step(np.r_[np.clip(dp / POS_SCALE, -1, 1), rot])

    def rotation_error(self, rotation) -> float:
        """Angle [rad] from the TCP's rotation to ``rotation`` (modulo the Panda hand's half turn)."""
        rel = Rotation.from_matrix(np.asarray(rotation) @ self.tcp()[:3, :3].T).magnitude()
        return min(rel, abs(np.pi - rel)) if self.uid == "panda" and self.half_turn_symmetric else rel

    def move(self, position, rotation, *, steps: int = 60, tol: float = 0.004, rot_tol: float = 0.05) -> float:
        """Step until within ``tol`` m of ``position`` and ``rot_tol`` rad of ``rotation`` (or
        ``steps`` run out); returns the position error [m]."""
        err = np.inf
        for _ in range(int(steps)):
            self.step_toward(position, rotation)
            err = float(np.linalg.norm(self.tcp()[:3, 3] - np.asarray(position)))
            if err < tol and self.rotation_error(rotation) < rot_tol:
                break
        return err

    def hold(self, steps: int) -> None:
        here = self.tcp()
        for _ in range(int(steps)):
            self.step_toward(here[:3, 3], here[:3, :3])

    def set_gripper(self, closed: bool, steps: int = 10) -> None:
        self.closed = bool(closed)
        self.hold(steps)


class GripperPlant:
    """What the deformable tasks' plants share: the TCP driver, the pinch point the MPC plans,
    ``apply`` (one MPC action over ``env_steps`` control steps from the actual TCP) and
    ``release``. Subclasses give ``observe`` and ``grasp_at`` (``RopePlant``) and set
    ``rotation`` (the TCP's) when grasping.

    Args:
        env: a coupled task env in ``pd_ee_delta_pose`` mode, reset.
        env_steps: control steps per MPC step (the MPC's step time = env_steps / control_freq).
        on_step: callback after every control step.
        perceived: the object's estimate from the sensors (None: the env's true particles).
        table_height: the table top [m] (None: the task's, read now).
    """

    def __init__(self, env, *, env_steps: int = 2, on_step=None, perceived=None,
                 table_height: float | None = None) -> None:
        self.u = env.unwrapped
        self.driver = TcpDriver(env, on_step=on_step)
        self.env_steps = int(env_steps)
        self.rotation = None
        self.target = None
        self.tcp_error: list[float] = []  # |commanded - actual| TCP after each MPC step [m]
        self.perceived = perceived
        self.table_height = float(self.u.task_spec().table_height if table_height is None else table_height)

    def grip_point(self) -> np.ndarray:
        """(3,) actual pinch point of the gripper [m]."""
        return self.u.grip_matrix()[:3, 3].copy()

    def _tcp_for_grip(self, grip) -> np.ndarray:
        """(3,) TCP position that puts the pinch point at ``grip`` with the grasp rotation."""
        return np.asarray(grip, float) - self.rotation @ self.u.grip_offset

    def _close_at(self, grip, approach: float, true_held) -> int:
        """Come down onto the pinch point ``grip`` (3,) [m] from ``approach`` m above it and
        close; returns the particles held: what the twin holds (the planner's belief) with a
        ``perceived`` estimate, else ``true_held()``, the plant's count."""
        grip = np.asarray(grip, float)
        d = self.driver
        d.closed = False
        d.move(self._tcp_for_grip(grip + [0, 0, approach]), self.rotation, steps=80, tol=0.006)
        d.move(self._tcp_for_grip(grip), self.rotation, steps=50, tol=0.003)
        d.set_gripper(True, steps=8)
        self.target = self.grip_point()
        if self.perceived is not None:
            self.perceived.update(True)
            return self.perceived.held()
        return true_held()

    def apply(self, action) -> None:
        action = np.asarray(action, dtype=np.float64)
        # from the actual TCP, as the MPC planned it: a commanded path the arm cannot follow
        # (reach, contact) must not run away from the robot
        start = self.driver.tcp()[:3, 3]
        self.target = self.grip_point() + action[:3]
        for k in range(1, self.env_steps + 1):
            self.driver.step_toward(start + (k / self.env_steps) * action[:3], self.rotation)
        self.tcp_error.append(float(np.linalg.norm(self.grip_point() - self.target)))

    def release(self) -> None:
        self.driver.set_gripper(False, steps=6)
        up = self.driver.tcp()[:3, 3] + [0, 0, 0.08]
        self.driver.move(up, self.rotation, steps=15)


class ManiSkillRopePlant(GripperPlant):
    """The rope task's robot and rope as a ``RopePlant`` for ``DeformableExecutor.run``.

    Args:
        env: a ``PhysflowStraightenRope-v1`` env in ``pd_ee_delta_pose`` mode, reset.
        env_steps: control steps per MPC step (the MPC's step time = env_steps / control_freq).
        grasp_height: TCP height above the table when closing [m]. end_overhang: how far beyond
            an end particle the TCP closes when asked to grasp the rope's end [m] (None: 1.5 cm
            for the spring-mass plants, whose controller springs need no rope between the jaws;
            minus half a link for the physx chain, whose end capsule the fingers must close on).
        on_step: callback after every control step.
        perceived: a ``PerceivedRope``: the rope's points and velocities from the sensors'
            estimate (None: the env's true particles, ``oracle.rope_particles``).
        table_height: the table top [m] (None: the task's, read now).
    """

    def __init__(self, env, *, env_steps: int = 2, grasp_height: float = 0.012, approach: float = 0.08,
                 end_overhang: float | None = None, on_step=None, perceived=None, table_height: float | None = None) -> None:
        if not hasattr(env.unwrapped, "rope_positions"):
            raise ValueError(f"ManiSkillRopePlant needs the rope task env, got {type(env.unwrapped).__name__}")
        super().__init__(env, env_steps=env_steps, on_step=on_step, perceived=perceived, table_height=table_height)
        if end_overhang is None:
            chain = getattr(self.u, "chain", None)
            end_overhang = 0.015 if chain is None else -chain.cfg.link_length / 2
        self.grasp_height, self.approach, self.end_overhang = float(grasp_height), float(approach), float(end_overhang)

    def _rope_points(self) -> np.ndarray:
        """(count,3) the rope's points now [m]: the estimate's centreline, or the env's particles."""
        if self.perceived is None:
            return self.u.rope_positions()
        self.perceived.update(self.driver.closed)
        return self.perceived.centreline()

    def observe(self):
        from physflow.plan.deformable.rope_rollout import RopeObservation

        points = self._rope_points()
        if self.perceived is None:
            vel = self.u.rope_velocities()
        else:
            vel = self.perceived.centreline_velocities()
        return RopeObservation(points, self.grip_point(), vel, 0.0)

    def grasp_at(self, tcp) -> int:
        tcp = np.asarray(tcp, dtype=np.float64)
        pts = self._rope_points()
        i = int(np.argmin(np.linalg.norm(pts - tcp, axis=1)))
        tangent = pts[min(i + 1, len(pts) - 1)] - pts[max(i - 1, 0)]
        # fingers close across the rope
        closing = np.array([-tangent[1], tangent[0]]) if np.linalg.norm(tangent[:2]) > 1e-6 else np.array([1.0, 0])
        # the two jaws are interchangeable for holding a rope: of the two closing directions take
        # the one nearer the TCP's rotation now (Spot's wrist roll otherwise runs into its limit)
        now = self.driver.tcp()[:3, :3]
        self.rotation = min((top_down_rotation(s * closing, self.u.robot_uids) for s in (1.0, -1.0)),
                            key=lambda r: Rotation.from_matrix(r @ now.T).magnitude())
        xy = tcp[:2].copy()
        if i in (0, len(pts) - 1) and np.linalg.norm(tangent[:2]) > 1e-6:
            # overhang the end: the held particles keep their curved shape, so hold as few as possible
            out = tangent[:2] / np.linalg.norm(tangent[:2]) * (1.0 if i == len(pts) - 1 else -1.0)
            xy = pts[i, :2] + self.end_overhang * out
        return self._close_at(np.r_[xy, self.table_height + self.grasp_height], self.approach, self.u.rope_held)

    def pull_taut(self, distance: float, *, speed: float = 0.01, low=None, high=None,
                  align: float = 0.0, held_span: float = 0.03) -> float:
        """Draw the held end ``distance`` m further away from the far end (horizontally, at
        ``speed`` m per control step), clipped to the box ``low``/``high`` (3,) [m]; returns
        the distance commanded. A taut rope sliding along itself straightens: kinetic friction
        opposes the (tangential) motion, leaving the tension's sideways pull on a bow unopposed.

        align: the largest turn [rad] about the vertical the gripper may make meanwhile to point
        the held end's first ``held_span`` m at the far end (0: no turn). The held particles keep
        the shape they were grasped in, so the held end stays hooked off the line the pull draws
        the rest onto; no pull can reach it (``held_end_angle``).
        """
        grip = self.grip_point()
        pts = held_end_first(self._rope_points(), grip)
        away = np.r_[grip[:2] - pts[-1, :2], 0.0]
        if np.linalg.norm(away) < 1e-6 or distance <= 0:
            return 0.0
        goal = grip + distance * away / np.linalg.norm(away)
        if low is not None:
            goal = np.clip(goal, low, high)
        turn = float(np.clip(held_end_angle(pts, held_span), -align, align)) if align > 0 else 0.0
        fast, self.driver.max_step = self.driver.max_step, float(speed)
        try:
            steps = int(np.ceil(max(np.linalg.norm(goal - grip) / speed, abs(turn) / TURN_PER_STEP))) + 5
            self.rotation = Rotation.from_rotvec([0.0, 0.0, turn]).as_matrix() @ self.rotation
            self.driver.move(self._tcp_for_grip(goal), self.rotation, steps=steps, tol=0.004)
        finally:
            self.driver.max_step = fast
        return float(np.linalg.norm(goal - grip))

    def set_down(self, *, hover: float = 0.005, speed: float = 0.005, steps: int = 30) -> None:
        """Lower the held rope slowly (``speed`` m per control step) to ``hover`` m above the
        grasp height, where it is: the held particles end just above the table. Pressing them
        into it (or arriving fast) makes the ground contact kick the rope (measured: 2.6 m/s
        at the held end, the far end thrown 3 cm toward it)."""
        low = np.r_[self.grip_point()[:2], self.table_height + self.grasp_height + hover]
        fast, self.driver.max_step = self.driver.max_step, float(speed)
        try:
            self.driver.move(self._tcp_for_grip(low), self.rotation, steps=steps, tol=0.003)
        finally:
            self.driver.max_step = fast


def held_end_first(points: np.ndarray, grip: np.ndarray) -> np.ndarray:
    """The centreline ``points`` (N,3) [m] ordered from the end nearer the pinch point ``grip``
    (3,) [m] (the held end) to the far end."""
    points = np.asarray(points)
    return points if np.linalg.norm(points[0] - grip) < np.linalg.norm(points[-1] - grip) else points[::-1]


def held_end_angle(points: np.ndarray, span: float) -> float:
    """The signed turn [rad] about +z that points the first ``span`` m of the centreline
    ``points`` (N,3) [m] (point 0 the held end) along the line from point 0 to the far end:
    the held segment's direction is from point 0 to the point ``span`` along the rope."""
    p = np.asarray(points, float)[:, :2]
    arc = np.r_[0.0, np.cumsum(np.linalg.norm(np.diff(p, axis=0), axis=1))]
    k = int(np.clip(np.searchsorted(arc, span), 1, len(p) - 1))
    held, line = p[k] - p[0], p[-1] - p[0]
    return float(np.arctan2(held[0] * line[1] - held[1] * line[0], held @ line))
