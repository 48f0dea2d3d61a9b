"""Rope-straightening scenarios for testing and benchmarking the deformable MPC in simulation.

A thin rope (chain) lies on the ground in a random smooth curve; its springs are built from the
curved particles. Its target flow is *the straightened rope's motion*: the simulator's own
response to a scripted pull of one end (raised by ``lift`` and drawn away from the other end
until the rope is taut, then set down), recorded every frame. The flow is reachable by the
model, and the MPC has to rediscover the gripper path from the particle flow alone.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from physflow.plan.deformable.gripper import GripperSpec
from physflow.plan.deformable.rope_rollout import GrippedRope

__all__ = ["curved_centreline", "chain_on_curve", "straightening_flow", "pulled_along", "end_to_end_ratio", "RopeScenario", "make_scenario"]


def curved_centreline(rng: np.random.Generator, count: int, length: float, *, max_bend: float = 5.0,
                      straightness_range: tuple[float, float] = (0.4, 0.8), height: float = 0.0) -> np.ndarray:
    """(count, 3) points [m], equally spaced by arc length, of a random smooth planar curve.

    The heading along the curve is a random linear trend plus one sine period, with total turn
    up to about ``max_bend`` rad; curves are redrawn until their end-to-end distance over
    ``length`` lies in ``straightness_range``. Centred at the origin, at z = ``height``.
    """
    s = np.linspace(0.0, 1.0, count)
    step = length / (count - 1)
    for _ in range(1000):
        a, b = rng.uniform(-1.0, 1.0, size=2)
        phase, start = rng.uniform(0.0, 2 * np.pi, size=2)
        heading = start + max_bend * (0.6 * a * (s - 0.5) + 0.4 * b * np.sin(2 * np.pi * s + phase))
        dxy = step * np.stack([np.cos(heading[:-1]), np.sin(heading[:-1])], axis=1)
        xy = np.concatenate([np.zeros((1, 2)), np.cumsum(dxy, axis=0)])
        if straightness_range[0] <= np.linalg.norm(xy[-1] - xy[0]) / length <= straightness_range[1]:
            break
    else:
        raise ValueError(f"no curve with straightness in {straightness_range} for max_bend {max_bend}")
    xy -= xy.mean(axis=0)
    return np.concatenate([xy, np.full((count, 1), float(height))], axis=1)


def chain_on_curve(points: np.ndarray, *, stiffness: float = 1e3, bending_stiffness: float | None = None):
    """A ``SpringMassBuilder`` of a chain through ``points`` (N, 3) [m]: springs i-(i+1) of Y =
    ``stiffness`` [N], and i-(i+2) of ``bending_stiffness`` if given (rest shape = the curve)."""
    from physflow.sim import SpringMassBuilder

    builder = SpringMassBuilder()
    ids = builder.add_particles(points)
    for k in range(len(ids) - 1):
        builder.add_spring(ids[k], ids[k + 1], stiffness=stiffness)
        if bending_stiffness and k + 2 < len(ids):
            builder.add_spring(ids[k], ids[k + 2], stiffness=bending_stiffness)
    return builder


def end_to_end_ratio(centreline: np.ndarray, length: float) -> float:
    """End-to-end distance over rope length (1 = straight and taut); centreline (N, 3) [m]."""
    return float(np.linalg.norm(centreline[-1] - centreline[0]) / length)


def straightening_flow(builder, params, *, grasp_particle: int = 0, duration: float = 1.5, lift: float = 0.03,
                       reach: float = 1.0, direction=None, overhang: float = 0.0,
                       gripper: GripperSpec = GripperSpec()) -> tuple[np.ndarray, np.ndarray]:
    """Simulate the scripted straightening pull; returns (positions (T, N, 3) [m], tcp (T, 3) [m]).

    The TCP starts at the grasped particle and moves, with a cosine speed profile, to the point
    ``reach`` x rope length beyond the far end along the far-end-to-grasp direction, rising
    ``lift`` m and setting down again. ``direction`` (2,): pull along this horizontal direction
    instead (from the far end). ``overhang`` [m]: grasp that far beyond the end particle along
    the rope's end direction, so the gripper holds only the last few particles (the held ones
    keep their curved shape: a grasp centred on the end leaves a ~2 cm hook on the straightened
    rope). One entry per simulator frame, the first at t = 0.
    """
    plant = GrippedRope(builder, worlds=1, params=params, gripper=gripper, frames_per_step=1)
    rest = builder.positions()
    far = rest[-1] if grasp_particle < len(rest) // 2 else rest[0]
    start = rest[grasp_particle].astype(np.float64)
    if overhang and grasp_particle in (0, len(rest) - 1):
        inner = rest[1] if grasp_particle == 0 else rest[-2]
        out = start[:2] - inner[:2]
        start[:2] += overhang * out / max(np.linalg.norm(out), 1e-9)
    length = float(np.sum(np.linalg.norm(np.diff(rest, axis=0), axis=1)))
    away = start[:2] - far[:2] if direction is None else np.asarray(direction, float)[:2]
    away = away / np.linalg.norm(away) if np.linalg.norm(away) > 1e-6 else np.array([1.0, 0.0])
    goal = np.array([*(far[:2] + reach * length * away), start[2]])
    frames = max(2, int(round(duration / plant.frame_dt)))
    tau = np.arange(frames + 1) / frames
    tcp = start + (0.5 - 0.5 * np.cos(np.pi * tau))[:, None] * (goal - start)
    tcp[:, 2] += lift * np.sin(np.pi * tau)
    return pulled_along(plant, tcp), tcp


def pulled_along(plant, tcp: np.ndarray) -> np.ndarray:
    """(T, N, 3) [m] the rope of ``plant`` (a ``GrippedRope`` of one frame per step) grasped
    at ``tcp[0]`` and drawn through the TCP positions ``tcp`` (T, 3) [m], one per frame; the
    first entry is the rope at t = 0."""
    plant.grasp_at(np.asarray(tcp[0], float))
    positions = [plant.observe().positions]
    for delta in np.diff(tcp, axis=0):
        plant.apply(delta)
        positions.append(plant.observe().positions)
    return np.asarray(positions)


@dataclass
class RopeScenario:
    """One seeded straightening problem.

    Attributes:
        builder: the rope (rest pose = the curved initial shape).
        params: ``SimParams`` of model and plant.
        flow_points: (T, N, 3) [m] target flow (one keypoint per particle); flow_fps its rate.
        tcp: (T, 3) [m] the scripted gripper path that produced the flow (ground truth).
        length: rope length [m].
        grasp_particle: the pulled particle.
    """

    builder: object
    params: object
    flow_points: np.ndarray
    flow_fps: float
    tcp: np.ndarray
    length: float
    grasp_particle: int

    @property
    def flow(self) -> tuple[np.ndarray, np.ndarray, float]:
        """``(points, visible, fps)`` accepted by the executor."""
        return self.flow_points, np.ones(self.flow_points.shape[:2], bool), self.flow_fps


def make_scenario(seed: int, *, count: int = 40, length: float = 0.4, params=None, duration: float = 1.5,
                  lift: float = 0.03, stiffness: float = 1e3, max_bend: float = 5.0) -> RopeScenario:
    """A seeded curved chain of ``count`` particles and its straightening flow."""
    from physflow.sim import SimParams

    if params is None:  # a light rope: k = Y/L ~ 1e5 N/m stays stable at dt = 1 ms
        params = SimParams(dt=1e-3, substeps=33, controller_Y=1e3, ground_friction=0.5)
    points = curved_centreline(np.random.default_rng(seed), count, length, max_bend=max_bend)
    builder = chain_on_curve(points, stiffness=stiffness)
    flow, tcp = straightening_flow(builder, params, grasp_particle=0, duration=duration, lift=lift)
    return RopeScenario(builder, params, flow.astype(np.float32), 1.0 / params.frame_dt, tcp, length, 0)
