"""The rope task's PhysX plant: an articulated chain of capsules in the ManiSkill scene.

A cross-engine check on the spring-mass plants: the rope's physics is SAPIEN/PhysX's
reduced-coordinate articulation, not physflow's. ``link_count`` capsules (radius ``radius``,
axis ``length / link_count`` between joint points, hemispherical caps overlapping the
neighbour's) hang one after another; consecutive capsules are joined by two revolute joints
at the same point (a massless-looking "knuckle" link between them: PhysX articulations have no
spherical joint in SAPIEN 3.0.3), bending about the link's z and then y axis, so the chain
bends in every direction but does not twist. Each joint has viscous damping (a drive of zero
stiffness toward zero velocity) and, optionally, stiffness toward straight. The joints keep
the links' spacing exactly (reduced coordinates): the chain cannot stretch.

Contacts are PhysX's, two-way: with the table, the floor and the robot (the gripper's fingers
close on a capsule and hold it by friction). Consecutive capsules overlap and never collide;
any two others do. The chain's shapes carry their own id group (``COLLISION_ID``), so the
ignore bits of the chain's neighbours never meet the robot's (SAPIEN's collision filter:
``set_collision_groups``).

Geometry: node k (k = 0..link_count) is the k-th joint point, 0 and link_count the rope's ends
(the axis ends; the caps reach ``radius`` beyond, as the volumetric rope's). Link i spans
nodes i..i+1 with its local x axis along the rope. Units: m, kg, s, N.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import sapien

__all__ = ["PhysxChainConfig", "PhysxChain", "link_rotations", "chain_qpos"]

COLLISION_ID = 0x7A1  # the chain's id group (lower 16 bits of g3): its ignore bits are its own
_X_TO_Z = sapien.Pose(q=[np.cos(-np.pi / 4), 0.0, np.sin(-np.pi / 4), 0.0])  # turns a joint's x axis onto z
_X_TO_Y = sapien.Pose(q=[np.cos(np.pi / 4), 0.0, 0.0, np.sin(np.pi / 4)])  # ... onto y


@dataclass(frozen=True)
class PhysxChainConfig:
    """length [m] of the axis between the end nodes; radius [m] of the capsules; link_count;
    density [kg/m^3] of the capsules (500: ~33 g for the task's rope, a twine's);
    knuckle_mass [kg] of each link between a joint pair; joint_damping [N m s/rad];
    joint_stiffness [N m/rad] toward straight; joint_friction: PhysX's joint friction coefficient
    (Coulomb friction proportional to the joint's reaction force; PhysX's default 0.05: without
    it the fingers' squeeze drives the light links unstable, NaN within a second; with it a
    chain under tension, hanging, stays bent off vertical); static / dynamic friction of the
    capsules; min_inertia [kg m^2]: each capsule's principal inertia is raised to it (a capsule's
    own is 0.6-1.8e-7; below ~1e-6, SAPIEN's floor for automatic inertia, the fingers' squeeze
    sends the chain to NaN within a second: measured); placement_margin [m]
    the chain is laid above the table; fixed_end: link 0 fixed where it is laid (a chain held
    at one end, as a fixed-base articulation: exact, where a drive pinning it is not)."""

    length: float = 0.40
    radius: float = 0.0075
    link_count: int = 24
    density: float = 500.0
    knuckle_mass: float = 2e-4
    joint_damping: float = 2e-4
    joint_stiffness: float = 0.0
    joint_friction: float = 0.05
    min_inertia: float = 1e-6
    static_friction: float = 0.6
    dynamic_friction: float = 0.5
    placement_margin: float = 5e-4

    def __post_init__(self):
        for name in ("length", "radius", "density", "knuckle_mass"):
            if not getattr(self, name) > 0:
                raise ValueError(f"PhysxChainConfig.{name} must be > 0, got {getattr(self, name)}")
        if not 2 <= self.link_count <= 29:  # 29: one ignore bit per neighbour pair, 28 of SAPIEN's 32 left free
            raise ValueError(f"PhysxChainConfig.link_count must lie in [2, 29], got {self.link_count}")
        if min(self.joint_damping, self.joint_stiffness, self.joint_friction) < 0:
            raise ValueError("PhysxChainConfig: joint damping, stiffness and friction must be >= 0")

    @property
    def link_length(self) -> float:
        """Axis length of one link [m] (node to node)."""
        return self.length / self.link_count

    @property
    def link_mass(self) -> float:
        """Mass of one capsule [kg] (its cylinder and two caps)."""
        return sum(_capsule_masses(self.radius, self.link_length, self.density))

    @property
    def link_inertia(self) -> np.ndarray:
        """(3,) principal inertia of one capsule about its centre [kg m^2], axis (x) first:
        I_x = m_c r^2/2 + m_s 2r^2/5, I_y = I_z = m_c (h^2/12 + r^2/4) + m_s (2r^2/5 + h^2/4 + 3hr/8)
        (m_c the cylinder's mass, m_s the two caps', h the cylinder's length)."""
        r, h = self.radius, self.link_length
        mc, ms = _capsule_masses(r, h, self.density)
        across = mc * (h**2 / 12 + r**2 / 4) + ms * (2 * r**2 / 5 + h**2 / 4 + 3 * h * r / 8)
        return np.array([mc * r**2 / 2 + ms * 2 * r**2 / 5, across, across])

    @property
    def mass(self) -> float:
        """Mass of the whole chain [kg]."""
        return self.link_count * self.link_mass + (self.link_count - 1) * self.knuckle_mass


def _capsule_masses(radius: float, length: float, density: float) -> tuple[float, float]:
    """(cylinder, both caps) masses [kg] of a capsule of ``radius`` and cylinder ``length``."""
    return density * np.pi * radius**2 * length, density * 4.0 / 3.0 * np.pi * radius**3


def link_rotations(nodes: np.ndarray) -> np.ndarray:
    """(N,3,3) link rotations whose x axes point along the segments of ``nodes`` (N+1,3):
    link 0's z axis as near to up as its x allows, each later link turned from the one before
    by a bend about z then about y (the joints' order), so no link twists about its axis."""
    seg = np.diff(np.asarray(nodes, dtype=np.float64), axis=0)
    t = seg / np.linalg.norm(seg, axis=1, keepdims=True)
    y = np.cross([0.0, 0.0, 1.0], t[0])
    y = y / np.linalg.norm(y) if np.linalg.norm(y) > 1e-9 else np.array([0.0, 1.0, 0.0])
    rot = [np.stack([t[0], y, np.cross(t[0], y)], axis=1)]
    for k in range(1, len(t)):
        a, b = _bend_angles(rot[-1].T @ t[k])
        rot.append(rot[-1] @ _rz(a) @ _ry(b))
    return np.stack(rot)


def _bend_angles(d: np.ndarray) -> tuple[float, float]:
    """(about z, about y) [rad] that turn the x axis onto the unit direction ``d`` (3,):
    Rz(a) Ry(b) x = (cos a cos b, sin a cos b, -sin b)."""
    return float(np.arctan2(d[1], d[0])), float(-np.arcsin(np.clip(d[2], -1.0, 1.0)))


def _rz(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def _ry(b: float) -> np.ndarray:
    c, s = np.cos(b), np.sin(b)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def chain_qpos(rotations: np.ndarray) -> np.ndarray:
    """(2(N−1),) joint angles [rad] (about z, about y per joint, the articulation's order) that
    give the link ``rotations`` (N,3,3) (each turned from the one before without twist)."""
    out = []
    for before, after in zip(rotations[:-1], rotations[1:]):
        out.extend(_bend_angles((before.T @ after)[:, 0]))
    return np.asarray(out)


def resample_nodes(points: np.ndarray, count: int) -> np.ndarray:
    """(count,3) points at equal arc-length steps along the polyline ``points`` (M,3)."""
    pts = np.asarray(points, dtype=np.float64)
    cum = np.r_[0.0, np.cumsum(np.linalg.norm(np.diff(pts, axis=0), axis=1))]
    s = np.linspace(0.0, cum[-1], int(count))
    return np.stack([np.interp(s, cum, pts[:, a]) for a in range(3)], axis=1)


class PhysxChain:
    """The chain in a ManiSkill scene (CPU PhysX, one env): its build, placement and reads."""

    def __init__(self, scene, cfg: PhysxChainConfig = PhysxChainConfig(), *, materials=(), name: str = "rope_chain"):
        """Build the articulation in ``scene`` (a ``ManiSkillScene``, inside ``_load_scene``);
        ``materials``: render materials the links cycle through in bands of three links."""
        self.cfg = cfg
        self.articulation = self._build(scene, cfg, list(materials), name)
        self.physx = self.articulation._objs[0]  # the raw PhysxArticulation: no tensor round-trip on CPU
        self.links = [link for link in self.physx.links if link.get_collision_shapes()]  # capsules, in order
        if len(self.links) != cfg.link_count:
            raise RuntimeError(f"PhysxChain: built {len(self.links)} capsule links, wanted {cfg.link_count}")

    @staticmethod
    def _build(scene, cfg: PhysxChainConfig, materials: list, name: str):
        h, r = cfg.link_length, cfg.radius
        physical = sapien.physx.PhysxMaterial(cfg.static_friction, cfg.dynamic_friction, 0.0)
        builder = scene.create_articulation_builder()
        builder.initial_pose = sapien.Pose([0.0, 0.0, 0.5])
        parent = None
        for i in range(cfg.link_count):
            link = builder.create_link_builder(parent)
            link.set_name(f"link_{i}")
            link.add_capsule_collision(radius=r, half_length=h / 2, material=physical, density=cfg.density)
            # the capsule's own inertia, raised to min_inertia (see PhysxChainConfig)
            link.set_mass_and_inertia(cfg.link_mass, sapien.Pose(), np.maximum(cfg.link_inertia, cfg.min_inertia))
            if materials:
                link.add_capsule_visual(radius=r, half_length=h / 2, material=materials[(i // 3) % len(materials)])
            # neighbours overlap at their shared node: pair (i-1, i) shares bit i-1, pair (i, i+1) bit i
            ignore = (1 << i if i < cfg.link_count - 1 else 0) | (1 << (i - 1) if i > 0 else 0)
            link.collision_groups = [1, 1, ignore, COLLISION_ID]
            if parent is not None:  # a joint about the knuckle's y axis, at this link's start node
                link.set_joint_name(f"bend_y_{i - 1}")
                link.set_joint_properties("revolute", [[-np.inf, np.inf]], _X_TO_Y,
                                          sapien.Pose([-h / 2, 0.0, 0.0]) * _X_TO_Y, damping=cfg.joint_damping)
            if i == cfg.link_count - 1:
                break
            knuckle = builder.create_link_builder(link)  # at this link's end node, bending about its z axis
            knuckle.set_name(f"knuckle_{i}")
            knuckle.set_mass_and_inertia(cfg.knuckle_mass, sapien.Pose(), np.full(3, 0.4 * cfg.knuckle_mass * r**2))
            knuckle.set_joint_name(f"bend_z_{i}")
            knuckle.set_joint_properties("revolute", [[-np.inf, np.inf]], sapien.Pose([h / 2, 0.0, 0.0]) * _X_TO_Z,
                                         _X_TO_Z, damping=cfg.joint_damping)
            parent = knuckle
        chain = builder.build(name=name)
        for joint in chain._objs[0].active_joints:
            joint.set_friction(cfg.joint_friction)
            joint.set_drive_properties(cfg.joint_stiffness, cfg.joint_damping)
            joint.set_drive_target(0.0)
        for link in chain._objs[0].links:  # no air drag: PhysX's default 0.05 1/s would slow a fall
            link.linear_damping = 0.0
            link.angular_damping = 0.0
        return chain

    # -- placement -------------------------------------------------------------------------
    def place(self, points: np.ndarray) -> None:
        """Lay the chain at rest along the polyline ``points`` (M,3) [m]: the nodes at equal
        arc-length steps along it, each link pointing to the next node (the chain's own link
        length is kept: a polyline of another length leaves the far end off its end)."""
        nodes = resample_nodes(points, self.cfg.link_count + 1)
        rot = link_rotations(nodes)
        h = self.cfg.link_length
        centre = nodes[0] + rot[0][:, 0] * h / 2
        self.physx.set_root_pose(sapien.Pose(centre, _quat_wxyz(rot[0])))
        self.physx.set_qpos(chain_qpos(rot).astype(np.float32))
        self.physx.set_qvel(np.zeros(self.physx.dof, dtype=np.float32))
        self.physx.set_root_linear_velocity(np.zeros(3, dtype=np.float32))
        self.physx.set_root_angular_velocity(np.zeros(3, dtype=np.float32))

    # -- reading ---------------------------------------------------------------------------
    def _link_frames(self) -> tuple[np.ndarray, np.ndarray]:
        """(N,3) link centres [m] and (N,3) their x axes (along the rope)."""
        poses = [link.entity_pose for link in self.links]
        centres = np.array([p.p for p in poses], dtype=np.float64)
        axes = np.array([p.to_transformation_matrix()[:3, 0] for p in poses], dtype=np.float64)
        return centres, axes

    def nodes(self) -> np.ndarray:
        """(link_count + 1, 3) the joint points and the two axis ends [m]: the ends of each
        link's axis, the two links' estimates of a shared joint point averaged."""
        centres, axes = self._link_frames()
        half = self.cfg.link_length / 2
        starts, ends = centres - half * axes, centres + half * axes
        return np.vstack([starts[:1], (ends[:-1] + starts[1:]) / 2, ends[-1:]])

    def axis_points(self, count: int) -> np.ndarray:
        """(count,3) points at equal arc-length steps along the chain's axis [m], 0 and count−1
        the ends (each link's axis is straight between its nodes)."""
        return resample_nodes(self.nodes(), count)

    def axis_velocities(self, count: int) -> np.ndarray:
        """(count,3) velocities [m/s] of the axis points ``axis_points(count)``: each point
        moves with its link (v + w x (p − c))."""
        centres, axes = self._link_frames()
        s = np.linspace(0.0, self.cfg.link_count, int(count))
        link = np.minimum(s.astype(int), self.cfg.link_count - 1)
        offset = (s - link - 0.5) * self.cfg.link_length
        v = np.array([self.links[k].linear_velocity for k in link], dtype=np.float64)
        w = np.array([self.links[k].angular_velocity for k in link], dtype=np.float64)
        return v + np.cross(w, axes[link] * offset[:, None])

    def centre_of_mass(self) -> np.ndarray:
        """(3,) the chain's centre of mass [m] (the knuckles sit at the joint points)."""
        m = self.cfg
        centres = self._link_frames()[0]
        knuckles = self.nodes()[1:-1]
        return (m.link_mass * centres.sum(0) + m.knuckle_mass * knuckles.sum(0)) / m.mass

    def held_links(self, contacts, gripper_entities: set, *, gap: float = 1e-3) -> list[int]:
        """Indices of the links touched (separation <= ``gap`` [m]) by two or more of the
        ``gripper_entities`` among ``contacts`` (the scene's ``get_contacts()``): the links the
        jaws pinch. PhysX reports pairs within the contact offset (2 cm), so the gap is checked."""
        index = {link.entity: i for i, link in enumerate(self.links)}
        touching: dict[int, set] = {}
        for contact in contacts:
            a, b = (body.entity for body in contact.bodies)
            if b in index:
                a, b = b, a
            if a not in index or b not in gripper_entities:
                continue
            if any(point.separation <= gap for point in contact.points):
                touching.setdefault(index[a], set()).add(b)
        return sorted(i for i, jaws in touching.items() if len(jaws) >= 2)

    def seg_ids(self) -> list[int]:
        """Segmentation ids of the capsule links (what the cameras label as the rope)."""
        return [int(link.entity.per_scene_id) for link in self.links]

    def privileged(self) -> dict:
        """The plant's values for a run's record (evaluation only)."""
        c = self.cfg
        return {"engine": "physx", "link_count": c.link_count, "link_length": c.link_length, "radius": c.radius,
                "link_mass": c.link_mass, "mass": c.mass, "joint_damping": c.joint_damping,
                "joint_stiffness": c.joint_stiffness, "joint_friction": c.joint_friction, "static_friction": c.static_friction,
                "dynamic_friction": c.dynamic_friction}


def _quat_wxyz(rotation: np.ndarray) -> np.ndarray:
    from scipy.spatial.transform import Rotation

    x, y, z, w = Rotation.from_matrix(rotation).as_quat()
    return np.array([w, x, y, z])
