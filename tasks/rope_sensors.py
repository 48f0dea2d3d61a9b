"""Segmented, noisy, partial point clouds of a particle object from depth sensors around it.

The object as a sensor sees it: the union of spheres of radius ``particle_radius`` about its
particles. Each sensor is a pinhole depth camera. Visibility is a z-buffer: points sampled on
the camera-facing half of every sphere are projected, and per pixel only the nearest survives,
so a sphere hidden behind others (the rope's interior, its far side) leaves no point. Occluders
(the gripper: spheres; a bin's walls: boxes) hide what lies behind them and are segmented away. Depth noise acts along
the viewing ray with standard deviation ``noise_floor + noise_quadratic · z²`` (stereo depth
error grows with the square of the distance); a fraction of the points are "flying pixels",
pushed back along their ray by 5-30 mm, as at depth edges. The result is the labelled object
cloud of each sensor in the world frame, what a segmented RGB-D camera gives.
Units: m; z up; a camera looks along its +z axis (OpenCV convention: x right, y down).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["DepthSensor", "Occluder", "BoxOccluder", "sensors_around", "sensor_clouds", "sphere_directions"]


@dataclass(frozen=True)
class DepthSensor:
    """A pinhole depth camera at ``position`` looking at ``target`` [m]; ``width`` x ``height``
    pixels, vertical field of view ``fov_deg``; depth noise std = ``noise_floor`` [m] +
    ``noise_quadratic`` [1/m] · depth²."""

    position: tuple
    target: tuple
    width: int = 320
    height: int = 240
    fov_deg: float = 55.0
    noise_floor: float = 3e-4
    noise_quadratic: float = 3e-3

    @property
    def focal(self) -> float:
        """Focal length [px]."""
        return 0.5 * self.height / np.tan(np.radians(self.fov_deg) / 2)

    def rotation(self) -> np.ndarray:
        """World-from-camera rotation (3,3): columns are the camera's x, y, z axes in the world."""
        eye, target = np.asarray(self.position, float), np.asarray(self.target, float)
        z = (target - eye) / np.linalg.norm(target - eye)
        x = np.cross(z, [0.0, 0.0, 1.0])
        x = x / np.linalg.norm(x) if np.linalg.norm(x) > 1e-9 else np.array([1.0, 0.0, 0.0])
        return np.stack([x, np.cross(z, x), z], axis=1)

    def depth_std(self, depth: np.ndarray) -> np.ndarray:
        """Noise std [m] at ``depth`` [m]."""
        return self.noise_floor + self.noise_quadratic * depth**2


@dataclass(frozen=True)
class Occluder:
    """An opaque sphere (a gripper) at ``centre`` [m] of ``radius`` [m]; its own points are segmented away."""

    centre: tuple
    radius: float


@dataclass(frozen=True)
class BoxOccluder:
    """An axis-aligned box (a bin's wall) between the sensors and the object: ``centre`` and
    ``half`` (3,) [m]."""

    centre: tuple
    half: tuple


def _box_hides(box: BoxOccluder, eye: np.ndarray, points: np.ndarray) -> np.ndarray:
    """(M,) bool: the segment eye -> point crosses ``box`` (slab test)."""
    lo = np.asarray(box.centre, float) - np.asarray(box.half, float)
    hi = np.asarray(box.centre, float) + np.asarray(box.half, float)
    ray = points - eye
    with np.errstate(divide="ignore", invalid="ignore"):
        t1, t2 = (lo - eye) / ray, (hi - eye) / ray
    t1 = np.where(ray == 0, np.where((eye >= lo) & (eye <= hi), -np.inf, np.inf), t1)
    t2 = np.where(ray == 0, np.where((eye >= lo) & (eye <= hi), np.inf, -np.inf), t2)
    enter = np.minimum(t1, t2).max(axis=1)
    leave = np.maximum(t1, t2).min(axis=1)
    return (enter <= leave) & (leave >= 0.0) & (enter <= 1.0)


def sensors_around(centre, *, count: int = 3, distance: float = 0.55, height: float = 0.40,
                   azimuth: float = 0.0, **options) -> tuple[DepthSensor, ...]:
    """``count`` sensors evenly spaced in azimuth around ``centre`` (3,) [m], ``distance`` away
    horizontally and ``height`` above it, all looking at it."""
    c = np.asarray(centre, dtype=np.float64)
    out = []
    for k in range(int(count)):
        a = azimuth + 2 * np.pi * k / count
        eye = c + [distance * np.cos(a), distance * np.sin(a), height]
        out.append(DepthSensor(tuple(eye), tuple(c), **options))
    return tuple(out)


def sphere_directions(count: int) -> np.ndarray:
    """``count`` nearly uniform unit vectors (a Fibonacci lattice), (count, 3)."""
    k = np.arange(count) + 0.5
    z = 1 - 2 * k / count
    phi = np.pi * (1 + 5**0.5) * k
    r = np.sqrt(1 - z**2)
    return np.c_[r * np.cos(phi), r * np.sin(phi), z]


def _hidden_by(occluders, eye: np.ndarray, points: np.ndarray) -> np.ndarray:
    """(M,) bool: the segment eye -> point passes through (or ends in) an occluder (a sphere or a box)."""
    hidden = np.zeros(len(points), bool)
    for occ in occluders:
        if isinstance(occ, BoxOccluder):
            hidden |= _box_hides(occ, eye, points)
            continue
        centre, radius = np.asarray(occ.centre, float), float(occ.radius)
        ray = points - eye
        length = np.linalg.norm(ray, axis=1)
        unit = ray / length[:, None]
        along = np.clip((centre - eye) @ unit.T, 0.0, length)  # nearest point of the segment
        closest = eye + unit * along[:, None]
        hidden |= np.linalg.norm(closest - centre, axis=1) < radius
    return hidden


def sensor_clouds(particles: np.ndarray, sensors, *, particle_radius: float, rng: np.random.Generator,
                  occluders=(), outlier_fraction: float = 0.01, samples_per_sphere: int = 160) -> list[np.ndarray]:
    """One world-frame cloud (N_i, 3) [m] per sensor of the particles (N,3) seen as spheres.

    ``rng`` draws the depth noise and the flying pixels (seed it for a repeatable recording).
    """
    x = np.asarray(particles, dtype=np.float64)
    dirs = sphere_directions(samples_per_sphere)
    clouds = []
    for sensor in sensors:
        eye, rot = np.asarray(sensor.position, float), sensor.rotation()
        surface = (x[:, None, :] + particle_radius * dirs[None]).reshape(-1, 3)
        facing = (np.repeat(eye[None] - x, len(dirs), axis=0) * np.tile(dirs, (len(x), 1))).sum(1) > 0
        surface = surface[facing]
        cam = (surface - eye) @ rot
        front = cam[:, 2] > 0.05
        surface, cam = surface[front], cam[front]
        f = sensor.focal
        u = np.floor(f * cam[:, 0] / cam[:, 2] + sensor.width / 2).astype(np.int64)
        v = np.floor(f * cam[:, 1] / cam[:, 2] + sensor.height / 2).astype(np.int64)
        inside = (u >= 0) & (u < sensor.width) & (v >= 0) & (v < sensor.height)
        surface, cam, pixel = surface[inside], cam[inside], (v * sensor.width + u)[inside]
        order = np.lexsort((cam[:, 2], pixel))  # per pixel, nearest first
        _, first = np.unique(pixel[order], return_index=True)
        seen = order[first]
        points, depth = surface[seen], cam[seen, 2]
        clear = ~_hidden_by(occluders, eye, points)
        points, depth = points[clear], depth[clear]
        ray = (points - eye) / np.linalg.norm(points - eye, axis=1, keepdims=True)
        shift = rng.normal(0.0, 1.0, len(points)) * sensor.depth_std(depth)
        flying = rng.uniform(size=len(points)) < outlier_fraction
        shift[flying] += rng.uniform(0.005, 0.03, flying.sum())
        clouds.append(points + ray * (shift / (ray @ rot[:, 2]))[:, None])  # depth noise along the ray
    return clouds
