"""Generate the URDF of Spot with arm from its published kinematics, in primitive shapes.

Two files, both written by ``write_spot_urdfs(folder)``:

- ``spot_arm.urdf``: ``root`` -> planar virtual joints ``root_x_joint`` (prismatic x, m),
  ``root_y_joint`` (prismatic y, m), ``root_yaw_joint`` (revolute z, rad) -> ``body`` (at the
  standing height) -> four legs welded in the standing pose (fixed joints) and the arm
  ``arm_sh0 .. arm_wr1`` + gripper ``arm_f1x`` (0 closed, -1.57 open) -> ``arm_tcp`` (fixed);
- ``spot_arm_ik.urdf``: the same without the virtual joints (``body`` is the root), used by the
  end-effector controller's IK (as ManiSkill's Fetch does).

Arm joint origins, axes, limits and link masses are Boston Dynamics' published values (see
REFERENCE.md); leg geometry uses the published hip and knee offsets. Shapes are boxes and
cylinders with approximate sizes; inertias are those of the shapes with the given masses.
"""

from __future__ import annotations

import os
from dataclasses import dataclass

import numpy as np

from . import RobotDescription

STAND_HEIGHT = 0.52  # body origin above the floor [m] in the standing pose (feet ~9 mm clear)
LEG_STAND = {"hip_x": 0.0, "hip_y": 0.8, "knee": -1.6}  # rad
BASE_JOINTS = ("root_x_joint", "root_y_joint", "root_yaw_joint")
ARM_JOINTS = ("arm_sh0", "arm_sh1", "arm_el0", "arm_el1", "arm_wr0", "arm_wr1")
GRIPPER_JOINT = "arm_f1x"
TCP_LINK = "arm_tcp"
TCP_IN_WR1 = (0.165, 0.0, 0.0)  # between the jaws, mid-length [m]
GRIPPER_OPEN, GRIPPER_CLOSED = -1.2, 0.0
# Keyframes (arm + gripper, rad): stowed = arm folded on the body; ready = hand forward-down.
ARM_STOWED = np.array([0.0, -3.1, 3.1, 0.0, 0.0, 0.0, 0.0])
ARM_READY = np.array([0.0, -1.2, 1.9, 0.0, 0.7, 0.0, GRIPPER_OPEN])


@dataclass(frozen=True)
class _Joint:
    name: str
    parent: str
    xyz: tuple
    axis: tuple
    lower: float
    upper: float
    velocity: float = 10.0
    effort: float = 200.0


# (joint, parent, origin xyz in parent, axis, lower, upper)
_ARM = [
    _Joint("arm_sh0", "body", (0.292, 0.0, 0.188), (0, 0, 1), -2.618, 3.1416),
    _Joint("arm_sh1", "arm_link_sh0", (0.0, 0.0, 0.0), (0, 1, 0), -3.1416, 0.5236),
    _Joint("arm_el0", "arm_link_sh1", (0.3385, 0.0, 0.0), (0, 1, 0), 0.0, 3.1416),
    _Joint("arm_el1", "arm_link_el0", (0.4033, 0.0, 0.075), (1, 0, 0), -2.7925, 2.7925),
    _Joint("arm_wr0", "arm_link_el1", (0.0, 0.0, 0.0), (0, 1, 0), -1.8326, 1.8326),
    _Joint("arm_wr1", "arm_link_wr0", (0.0, 0.0, 0.0), (1, 0, 0), -2.8798, 2.8798),
    _Joint("arm_f1x", "arm_link_wr1", (0.11745, 0.0, 0.01482), (0, 1, 0), -1.57, 0.0),
]
_MASS = {"body": 32.86, "arm_link_sh0": 2.336, "arm_link_sh1": 0.26, "arm_link_el0": 0.725,
         "arm_link_el1": 0.725, "arm_link_wr0": 0.98, "arm_link_wr1": 0.785, "arm_link_fngr": 0.2}
# Visual/collision shapes per link: (kind, size, xyz) with kind "box" (full sizes) or
# "cyl" (radius, length, axis letter); xyz is the shape centre in the link frame.
_SHAPES = {
    "body": [("box", (0.84, 0.24, 0.18), (0.0, 0.0, 0.0))],
    "arm_link_sh0": [("cyl", (0.045, 0.09, "y"), (0.0, 0.0, 0.0))],
    "arm_link_sh1": [("cyl", (0.035, 0.30, "x"), (0.17, 0.0, 0.0))],
    "arm_link_el0": [("cyl", (0.032, 0.12, "x"), (0.06, 0.0, 0.04))],
    "arm_link_el1": [("cyl", (0.032, 0.26, "x"), (-0.15, 0.0, 0.0))],
    "arm_link_wr0": [("cyl", (0.035, 0.07, "x"), (0.03, 0.0, 0.0))],
    "arm_link_wr1": [("box", (0.06, 0.065, 0.05), (0.08, 0.0, 0.0)),
                     ("box", (0.09, 0.04, 0.02), (0.16, 0.0, -0.012))],  # fixed lower jaw
    "arm_link_fngr": [("box", (0.09, 0.04, 0.02), (0.045, 0.0, -0.0028))],  # moving jaw
}
_COLOR = {"body": (0.95, 0.75, 0.10), "arm": (0.12, 0.12, 0.12), "leg": (0.2, 0.2, 0.2)}


def _inertia_xml(mass: float, shapes) -> str:
    """Inertia of the first shape with ``mass`` (kg); enough for a PD-held articulation."""
    kind, size, xyz = shapes[0]
    if kind == "box":
        a, b, c = size
        ixx, iyy, izz = mass * (b*b + c*c) / 12, mass * (a*a + c*c) / 12, mass * (a*a + b*b) / 12
    else:
        r, length, axis = size
        ax, rad = mass * r * r / 2, mass * (3 * r * r + length * length) / 12
        ixx, iyy, izz = [(ax if axis == k else rad) for k in "xyz"]
    return (f'<inertial><origin xyz="{xyz[0]} {xyz[1]} {xyz[2]}"/><mass value="{mass}"/>'
            f'<inertia ixx="{ixx:.6g}" ixy="0" ixz="0" iyy="{iyy:.6g}" iyz="0" izz="{izz:.6g}"/></inertial>')


def _geom_xml(kind, size, xyz) -> tuple[str, str]:
    if kind == "box":
        return f'<box size="{size[0]} {size[1]} {size[2]}"/>', f'xyz="{xyz[0]} {xyz[1]} {xyz[2]}"'
    r, length, axis = size
    rpy = {"x": "0 1.5707963 0", "y": "1.5707963 0 0", "z": "0 0 0"}[axis]
    return f'<cylinder radius="{r}" length="{length}"/>', f'xyz="{xyz[0]} {xyz[1]} {xyz[2]}" rpy="{rpy}"'


def _link_xml(name: str, mass: float, shapes, color, collide: bool = True) -> str:
    parts = [f'<link name="{name}">', _inertia_xml(mass, shapes)]
    for kind, size, xyz in shapes:
        geom, origin = _geom_xml(kind, size, xyz)
        parts.append(f'<visual><origin {origin}/><geometry>{geom}</geometry>'
                     f'<material name="{name}_mat"><color rgba="{color[0]} {color[1]} {color[2]} 1"/></material></visual>')
        if collide:
            parts.append(f'<collision><origin {origin}/><geometry>{geom}</geometry></collision>')
    parts.append("</link>")
    return "".join(parts)


def _empty_link(name: str) -> str:
    return (f'<link name="{name}"><inertial><mass value="0.01"/>'
            f'<inertia ixx="1e-5" ixy="0" ixz="0" iyy="1e-5" iyz="0" izz="1e-5"/></inertial></link>')


def _leg_xml(prefix: str, sx: float, sy: float) -> str:
    """One leg welded in the standing pose: hip (x-roll), upper leg (y-pitch), lower leg (knee)."""
    hx, hy, kn = LEG_STAND["hip_x"], LEG_STAND["hip_y"], LEG_STAND["knee"]
    upper = [("box", (0.06, 0.05, 0.34), (0.0, 0.0, -0.15))]
    lower = [("cyl", (0.018, 0.32, "z"), (0.0, 0.0, -0.16)), ("cyl", (0.035, 0.05, "y"), (0.0, 0.0, -0.3365))]
    return "".join([
        _link_xml(f"{prefix}_hip", 1.68, [("cyl", (0.05, 0.09, "x"), (0.0, 0.0, 0.0))], _COLOR["leg"]),
        _link_xml(f"{prefix}_uleg", 2.34, upper, _COLOR["leg"]),
        _link_xml(f"{prefix}_lleg", 0.35, lower, _COLOR["leg"]),
        f'<joint name="{prefix}_hx" type="fixed"><parent link="body"/><child link="{prefix}_hip"/>'
        f'<origin xyz="{sx * 0.29785} {sy * 0.055} 0" rpy="{hx} 0 0"/></joint>',
        f'<joint name="{prefix}_hy" type="fixed"><parent link="{prefix}_hip"/><child link="{prefix}_uleg"/>'
        f'<origin xyz="0 {sy * 0.110945} 0" rpy="0 {hy} 0"/></joint>',
        f'<joint name="{prefix}_kn" type="fixed"><parent link="{prefix}_uleg"/><child link="{prefix}_lleg"/>'
        f'<origin xyz="0.025 0 -0.3205" rpy="0 {kn} 0"/></joint>',
    ])


def _arm_xml() -> str:
    parts = []
    for name in ["arm_link_sh0", "arm_link_sh1", "arm_link_el0", "arm_link_el1", "arm_link_wr0",
                 "arm_link_wr1", "arm_link_fngr"]:
        parts.append(_link_xml(name, _MASS[name], _SHAPES[name], _COLOR["arm"]))
    children = ["arm_link_sh0", "arm_link_sh1", "arm_link_el0", "arm_link_el1", "arm_link_wr0",
                "arm_link_wr1", "arm_link_fngr"]
    for j, child in zip(_ARM, children):
        parts.append(
            f'<joint name="{j.name}" type="revolute"><parent link="{j.parent}"/><child link="{child}"/>'
            f'<origin xyz="{j.xyz[0]} {j.xyz[1]} {j.xyz[2]}"/><axis xyz="{j.axis[0]} {j.axis[1]} {j.axis[2]}"/>'
            f'<limit lower="{j.lower}" upper="{j.upper}" velocity="{j.velocity}" effort="{j.effort}"/></joint>')
    parts.append(_empty_link(TCP_LINK))
    parts.append(f'<joint name="arm_tcp_joint" type="fixed"><parent link="arm_link_wr1"/><child link="{TCP_LINK}"/>'
                 f'<origin xyz="{TCP_IN_WR1[0]} {TCP_IN_WR1[1]} {TCP_IN_WR1[2]}"/></joint>')
    return "".join(parts)


def _base_xml() -> str:
    """Planar virtual joints root -> x -> y -> yaw -> body (body at STAND_HEIGHT)."""
    return "".join([
        _empty_link("root"), _empty_link("base_x_link"), _empty_link("base_y_link"),
        '<joint name="root_x_joint" type="prismatic"><parent link="root"/><child link="base_x_link"/>'
        '<axis xyz="1 0 0"/><limit lower="-10" upper="10" velocity="1.5" effort="5000"/></joint>',
        '<joint name="root_y_joint" type="prismatic"><parent link="base_x_link"/><child link="base_y_link"/>'
        '<axis xyz="0 1 0"/><limit lower="-10" upper="10" velocity="1.5" effort="5000"/></joint>',
        '<joint name="root_yaw_joint" type="revolute"><parent link="base_y_link"/><child link="body"/>'
        f'<origin xyz="0 0 {STAND_HEIGHT}"/><axis xyz="0 0 1"/>'
        '<limit lower="-6.2832" upper="6.2832" velocity="2.0" effort="5000"/></joint>',
    ])


def spot_urdf_text(with_base: bool = True) -> str:
    """The URDF as a string; ``with_base=False`` gives the IK variant rooted at ``body``."""
    body = _link_xml("body", _MASS["body"], _SHAPES["body"], _COLOR["body"])
    legs = "".join(_leg_xml(p, sx, sy) for p, sx, sy in
                   [("fl", 1, 1), ("fr", 1, -1), ("hl", -1, 1), ("hr", -1, -1)])
    base = _base_xml() if with_base else ""
    name = "spot_arm" if with_base else "spot_arm_ik"
    return f'<?xml version="1.0"?>\n<robot name="{name}">{base}{body}{legs}{_arm_xml()}</robot>\n'


def default_asset_folder() -> str:
    """``robots/assets`` of this package if writable, else ``~/.cache/physflow/robots``."""
    here = os.path.join(os.path.dirname(os.path.abspath(__file__)), "assets")
    if os.access(here, os.W_OK) or not os.path.exists(here) and os.access(os.path.dirname(here), os.W_OK):
        return here
    return os.path.join(os.path.expanduser("~"), ".cache", "physflow", "robots")


def write_spot_urdfs(folder: str | None = None) -> tuple[str, str]:
    """Write (if missing or stale) both URDFs into ``folder``; return (full, ik) paths."""
    folder = folder or default_asset_folder()
    os.makedirs(folder, exist_ok=True)
    paths = []
    for with_base, fname in [(True, "spot_arm.urdf"), (False, "spot_arm_ik.urdf")]:
        path = os.path.join(folder, fname)
        text = spot_urdf_text(with_base)
        old = open(path).read() if os.path.exists(path) else None
        if old != text:
            tmp = f"{path}.{os.getpid()}.tmp"
            with open(tmp, "w") as f:
                f.write(text)
            os.replace(tmp, path)  # atomic: parallel test workers never see a half file
        paths.append(path)
    return paths[0], paths[1]


def spot_description() -> RobotDescription:
    """Spot's ``RobotDescription``; qpos order: base x, y, yaw, six arm joints, gripper."""
    full, _ = write_spot_urdfs()
    return RobotDescription(
        uid="spot_arm",
        urdf_path=full,
        tcp_link=TCP_LINK,
        ik_root_link="body",
        qpos_joint_names=BASE_JOINTS + ARM_JOINTS + (GRIPPER_JOINT,),
        arm_joint_names=ARM_JOINTS,
        gripper_joint_names=(GRIPPER_JOINT,),
        base_joint_names=BASE_JOINTS,
        gripper_open=GRIPPER_OPEN,
        gripper_closed=GRIPPER_CLOSED,
        home_qpos=np.concatenate([np.zeros(3), ARM_READY]),
        retract_qpos=np.concatenate([np.zeros(3), ARM_STOWED[:6], [GRIPPER_OPEN]]),
        turn_joint="arm_sh0",
    )
