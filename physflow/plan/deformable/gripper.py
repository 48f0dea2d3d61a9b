"""The gripper of the deformable MPC as spring-mass controller points, and TCP path bounds.

PhysTwin-MPC models a parallel gripper as 8 kinematic controller points on a cube of half-size
``half_size`` (1 cm) around the tool centre point (TCP), attached to the rope by controller
springs. An action is a TCP displacement per MPC step [m] (and optionally a yaw change [rad]
about z); a step of F frames moves the points linearly (yaw: linearly in angle) frame by frame.
"""

from __future__ import annotations

import copy
from dataclasses import dataclass

import numpy as np

__all__ = ["GripperSpec", "add_gripper", "gripper_builder", "builder_from_model", "project_tcp_path", "gripper_points"]

_CUBE = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)], dtype=np.float64)


@dataclass(frozen=True, kw_only=True)
class GripperSpec:
    """Gripper geometry and grasp.

    Attributes:
        half_size: half edge of the controller-point cube [m].
        grasp_radius: particles within this distance of a controller point are attached [m].
        max_neighbours: at most this many particles per controller point.
    """

    half_size: float = 0.01
    grasp_radius: float = 0.03
    max_neighbours: int = 20

    def __post_init__(self):
        if not self.half_size > 0:
            raise ValueError(f"GripperSpec.half_size must be > 0, got {self.half_size}")
        if not self.grasp_radius > 0:
            raise ValueError(f"GripperSpec.grasp_radius must be > 0, got {self.grasp_radius}")
        if int(self.max_neighbours) < 1:
            raise ValueError(f"GripperSpec.max_neighbours must be >= 1, got {self.max_neighbours}")


def gripper_points(tcp: np.ndarray, yaw: np.ndarray | float, half_size: float) -> np.ndarray:
    """Controller positions (..., 8, 3) [m] for TCP positions (..., 3) and yaw (...) [rad]."""
    tcp = np.asarray(tcp, dtype=np.float64)
    yaw = np.broadcast_to(np.asarray(yaw, dtype=np.float64), tcp.shape[:-1])
    c, s = np.cos(yaw)[..., None], np.sin(yaw)[..., None]
    off = half_size * _CUBE
    x = c * off[:, 0] - s * off[:, 1]
    y = s * off[:, 0] + c * off[:, 1]
    z = np.broadcast_to(off[:, 2], x.shape)
    return tcp[..., None, :] + np.stack([x, y, z], axis=-1)


def add_gripper(builder, tcp, spec: GripperSpec) -> list[int]:
    """Add the 8 gripper controller points around ``tcp`` [m] to ``builder``; returns their ids."""
    return [builder.add_controller(p) for p in gripper_points(np.asarray(tcp, float), 0.0, spec.half_size)]


def gripper_builder(source, spec: GripperSpec):
    """(builder, controller ids): a copy of ``source`` (a builder or a model) plus the gripper.

    The caller's builder is deep-copied, so adding the gripper leaves it untouched.
    """
    from physflow.sim import SpringMassBuilder, SpringMassModel

    if isinstance(source, SpringMassBuilder):
        builder = copy.deepcopy(source)
    elif isinstance(source, SpringMassModel):
        builder = builder_from_model(source)
    else:
        raise TypeError(f"expected a SpringMassBuilder or SpringMassModel, got {type(source).__name__}")
    return builder, add_gripper(builder, builder.positions()[0], spec)


def builder_from_model(model):
    """A ``SpringMassBuilder`` holding a model's object (rest pose, masses, pins, per-spring Y).

    Used to re-instantiate an identified model with B worlds and the gripper's controller
    points; the model's own controllers are not copied.
    """
    from physflow.sim import SpringMassBuilder

    arrays = model.host_arrays()
    builder = SpringMassBuilder()
    mass, pinned = arrays["particle_mass"], arrays["particle_pinned"]
    obj = arrays["particle_object"]
    rest = np.asarray(model.rest_positions)
    for object_id in np.unique(obj):
        sel = np.flatnonzero(obj == object_id)
        if not np.array_equal(sel, np.arange(sel[0], sel[-1] + 1)):
            raise ValueError("builder_from_model needs each object's particles to be contiguous")
        builder.add_particles(rest[sel], mass=mass[sel], object_id=int(object_id), pinned=pinned[sel])
    stiffness = np.exp(arrays["spring_log_stiffness"])
    for (i, j), length, y in zip(arrays["spring_indices"], arrays["spring_rest_length"], stiffness):
        builder.add_spring(int(i), int(j), stiffness=float(y), rest_length=float(length))
    return builder


def project_tcp_path(deltas: np.ndarray, tcp: np.ndarray, low: np.ndarray, high: np.ndarray) -> np.ndarray:
    """Make TCP displacement sequences respect the workspace box.

    Args:
        deltas: (K, H, 3) or (K, H, 3 + extra) per-step TCP displacements [m] (extra columns,
            e.g. yaw, pass through).
        tcp: (3,) current TCP position [m].
        low, high: (3,) workspace box [m] (its z range is the height bound).

    Returns the same shape, with each position p_t = clip(p_{t-1} + d_t, low, high) and
    d_t replaced by p_t - p_{t-1}.
    """
    out = np.array(deltas, dtype=np.float64, copy=True)
    position = np.broadcast_to(np.clip(np.asarray(tcp, dtype=np.float64), low, high), (out.shape[0], 3)).copy()
    for t in range(out.shape[1]):
        nxt = np.clip(position + out[:, t, :3], low, high)
        out[:, t, :3] = nxt - position
        position = nxt
    return out
