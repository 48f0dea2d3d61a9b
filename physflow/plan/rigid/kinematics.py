"""Serial kinematic chains parsed from URDF (yourdfpy) and built as CasADi expressions.

A chain runs from a base link to a tip link through revolute, continuous, prismatic and fixed
joints. ``planar_base=True`` prepends virtual joints x [m], y [m], yaw [rad] for a mobile base
(whole-body planning, as ManiSkill's Fetch does); the chain's base is then the link "world" and the
URDF root moves with the virtual joints. Poses are (4,4) matrices in the base frame.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np


@dataclass(frozen=True)
class ChainJoint:
    """One joint of a chain: kind in {revolute, prismatic, fixed}; origin (4,4) parent->joint."""

    name: str
    kind: str
    child: str
    origin: np.ndarray
    axis: np.ndarray
    lower: float = -np.inf
    upper: float = np.inf
    velocity: float = np.inf


@dataclass
class KinematicChain:
    """Joints from ``base_link`` to ``tip_link``; active joints in chain order.

    lower, upper (n,) [rad or m]; velocity (n,) [rad/s or m/s].
    """

    joints: list[ChainJoint]
    base_link: str
    tip_link: str
    _fk_cache: dict = field(default_factory=dict, repr=False)

    @property
    def active(self) -> list[ChainJoint]:
        return [j for j in self.joints if j.kind != "fixed"]

    @property
    def dof(self) -> int:
        return len(self.active)

    @property
    def joint_names(self) -> list[str]:
        return [j.name for j in self.active]

    @property
    def links(self) -> list[str]:
        return [self.base_link] + [j.child for j in self.joints]

    @property
    def lower(self) -> np.ndarray:
        return np.array([j.lower for j in self.active])

    @property
    def upper(self) -> np.ndarray:
        return np.array([j.upper for j in self.active])

    @property
    def velocity(self) -> np.ndarray:
        return np.array([j.velocity for j in self.active])

    @classmethod
    def from_urdf(
        cls,
        urdf: str | Path,
        tip_link: str,
        base_link: str | None = None,
        *,
        planar_base: bool = False,
        base_limits: tuple[float, float] = (-10.0, 10.0),
        base_velocity: tuple[float, float] = (1.0, 1.0),
    ) -> "KinematicChain":
        """Parse ``urdf`` and keep the joints from ``base_link`` (default: the root) to ``tip_link``.

        base_limits: planar x/y range [m]; base_velocity: (linear m/s, yaw rad/s).
        """
        import yourdfpy

        path = Path(urdf)
        if not path.is_file():
            raise FileNotFoundError(f"URDF not found: {path}")
        robot = yourdfpy.URDF.load(str(path), load_meshes=False, build_scene_graph=False,
                                   build_collision_scene_graph=False, load_collision_meshes=False).robot
        by_child = {j.child: j for j in robot.joints}
        link_names = {link.name for link in robot.links}
        if tip_link not in link_names:
            raise KeyError(f"{path.name}: no link '{tip_link}' (links: {sorted(link_names)})")
        path_joints = []
        link = tip_link
        while link in by_child and link != base_link:
            joint = by_child[link]
            path_joints.append(joint)
            link = joint.parent
        root = link
        if base_link is not None and root != base_link:
            raise KeyError(f"{path.name}: '{tip_link}' is not below '{base_link}'")
        joints = []
        if planar_base:
            lo, hi = base_limits
            eye = np.eye(4)
            joints += [
                ChainJoint("base_x", "prismatic", "_base_x", eye, np.array([1.0, 0, 0]), lo, hi, base_velocity[0]),
                ChainJoint("base_y", "prismatic", "_base_y", eye, np.array([0, 1.0, 0]), lo, hi, base_velocity[0]),
                ChainJoint("base_yaw", "revolute", root, eye, np.array([0, 0, 1.0]), -np.pi, np.pi,
                           base_velocity[1]),
            ]
        for j in reversed(path_joints):
            origin = np.eye(4) if j.origin is None else np.asarray(j.origin, dtype=float)
            axis = np.array([1.0, 0, 0]) if j.axis is None else np.asarray(j.axis, dtype=float)
            if j.mimic is not None:
                raise ValueError(f"{path.name}: mimic joint '{j.name}' on the chain is not supported")
            if j.type == "fixed":
                joints.append(ChainJoint(j.name, "fixed", j.child, origin, axis))
                continue
            if j.type not in ("revolute", "continuous", "prismatic"):
                raise ValueError(f"{path.name}: joint '{j.name}' has unsupported type '{j.type}'")
            lim = j.limit
            lower = -np.inf if j.type == "continuous" or lim is None or lim.lower is None else float(lim.lower)
            upper = np.inf if j.type == "continuous" or lim is None or lim.upper is None else float(lim.upper)
            vel = np.inf if lim is None or lim.velocity is None else float(lim.velocity)
            kind = "prismatic" if j.type == "prismatic" else "revolute"
            joints.append(ChainJoint(j.name, kind, j.child, origin, axis / np.linalg.norm(axis), lower, upper, vel))
        return cls(joints, "world" if planar_base else root, tip_link)

    # --- symbolic -------------------------------------------------------------------------
    def symbolic_link_poses(self, q) -> dict:
        """CasADi (4,4) pose of every chain link in the base frame, for a symbolic q (n,)."""
        import casadi as ca

        poses = {self.base_link: ca.SX.eye(4) if isinstance(q, ca.SX) else ca.MX.eye(4)}
        current = poses[self.base_link]
        k = 0
        for j in self.joints:
            current = current @ j.origin
            if j.kind == "revolute":
                current = current @ _axis_rotation(j.axis, q[k])
                k += 1
            elif j.kind == "prismatic":
                current = current @ _axis_translation(j.axis, q[k])
                k += 1
            poses[j.child] = current
        return poses

    def fk_function(self, link: str | None = None):
        """casadi.Function q (n,) -> pose (4,4) of ``link`` (default: the tip)."""
        import casadi as ca

        link = self.tip_link if link is None else link
        if link not in self._fk_cache:
            if link not in self.links:
                raise KeyError(f"link '{link}' is not on the chain {self.links}")
            q = ca.SX.sym("q", self.dof)
            self._fk_cache[link] = ca.Function(f"fk_{link}", [q], [self.symbolic_link_poses(q)[link]])
        return self._fk_cache[link]

    def fk(self, q: np.ndarray, link: str | None = None) -> np.ndarray:
        """Numeric pose (4,4) of ``link`` for joint values q (n,)."""
        q = np.asarray(q, dtype=float)
        if q.shape != (self.dof,):
            raise ValueError(f"q must have shape ({self.dof},) for joints {self.joint_names}; got {q.shape}")
        return np.asarray(self.fk_function(link)(q))

    def clip(self, q: np.ndarray) -> np.ndarray:
        """q clipped into the joint limits."""
        return np.clip(q, self.lower, self.upper)


def _axis_rotation(axis: np.ndarray, angle):
    """(4,4) CasADi rotation about a unit axis (Rodrigues)."""
    import casadi as ca

    x, y, z = (float(v) for v in axis)
    c, s = ca.cos(angle), ca.sin(angle)
    v = 1 - c
    rot = ca.vertcat(
        ca.horzcat(c + x * x * v, x * y * v - z * s, x * z * v + y * s, 0),
        ca.horzcat(y * x * v + z * s, c + y * y * v, y * z * v - x * s, 0),
        ca.horzcat(z * x * v - y * s, z * y * v + x * s, c + z * z * v, 0),
        ca.horzcat(0, 0, 0, 1),
    )
    return rot


def _axis_translation(axis: np.ndarray, dist):
    import casadi as ca

    x, y, z = (float(v) for v in axis)
    return ca.vertcat(
        ca.horzcat(1, 0, 0, x * dist),
        ca.horzcat(0, 1, 0, y * dist),
        ca.horzcat(0, 0, 1, z * dist),
        ca.horzcat(0, 0, 0, 1),
    )


def panda_chain() -> KinematicChain:
    """Panda arm, panda_link0 -> panda_hand_tcp, 7 revolute joints."""
    from physflow.robots.panda import PANDA_TCP_LINK, panda_urdf_path

    return KinematicChain.from_urdf(panda_urdf_path(), PANDA_TCP_LINK, "panda_link0")
