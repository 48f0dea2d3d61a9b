"""Run the physflow pipeline on your own object: rigid in ``PhysflowCustomRigid-v1``, spring-mass in
``PhysflowCustomDeformable-v1``.

The scene is the shared physflow scene (table, cameras, Panda or Spot) with one
``physflow.sim.objects.RigidObject`` standing on the table at ``start`` = (x, y, yaw) and a goal
pose ``goal`` = (x, y, z, yaw) [m, rad] for its base frame (``physflow.tasks.custom_rigid``), or
one ``DeformableObject`` resting at ``start`` = (x, y, yaw) to be moved so its centroid is over
``goal`` = (x, y) [m] (``physflow.tasks.custom_deformable``: PlushToBin's run path, perceived by
default).

>>> obj = rigid_from_mesh("bracket.obj")
>>> results, folder = run_custom_rigid(obj, start=(-0.05, -0.12, 0.3), goal=(0.05, 0.12, 0.0, 0.3))
>>> soft = deformable_from_mesh("sponge.obj", spacing=0.01, stiffness=5e3)
>>> results, folder = run_custom_deformable(soft, start=(-0.10, -0.15, 0.3), goal=(-0.02, 0.10))
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from physflow.tasks import CUSTOM_DEFORMABLE_TASK_ID, CUSTOM_TASK_ID

# a custom spring-mass object's run: PlushToBin's shipped settings (its run path), the object's own keys aside
PLUSH_CONFIG = "configs/plush_to_bin_panda.yaml"


def deformable_defaults() -> dict:
    """The sections of PlushToBin's shipped config (``PLUSH_CONFIG``), without its task, robot and seed."""
    from importlib.resources import files

    import yaml

    data = yaml.safe_load(files("physflow.tasks").joinpath(PLUSH_CONFIG).read_text())
    return {k: v for k, v in data.items() if k not in ("task", "robot", "seed")}


def run_custom_rigid(obj, *, start, goal, keyframes=None, flow_file=None, robot: str = "panda", seed: int = 0,
                     out_dir=None, config: dict | None = None, show_progress: bool = True, **env_kwargs):
    """Run the physflow pipeline on ``obj`` (a ``RigidObject``); returns (results, run folder).

    keyframes: optional (M,4,4) object poses the imagined motion passes through; flow_file: an
    ``ObjectFlow`` .npz to execute instead of generating one. config: more ``TaskConfig`` keys
    (e.g. ``{"flow": {"candidates": 2}}``); out_dir: the run folder (default under out/runs).
    """
    from physflow.run.config import validate_config
    from physflow.run.runner import run_task

    data = dict(config or {})
    data.update(task=CUSTOM_TASK_ID, robot=robot, seed=seed)
    if flow_file is not None:
        data["flow"] = dict(data.get("flow", {}), source="file", file=str(flow_file))
    cfg = validate_config(data)
    kf = None if keyframes is None else np.asarray(keyframes, float)
    if kf is not None and (kf.ndim != 3 or kf.shape[1:] != (4, 4)):
        raise ValueError(f"keyframes: expected (M, 4, 4) poses, got shape {kf.shape}")
    env_kwargs = dict(env_kwargs, custom_object=obj, start=start, goal=goal)
    return run_task(cfg, out_dir=None if out_dir is None else Path(out_dir), show_progress=show_progress,
                    env_kwargs=env_kwargs, keyframes=kf)


def _merged(base: dict, over: dict) -> dict:
    """``base`` with ``over``'s keys, sections (dicts) merged key by key."""
    out = dict(base)
    for key, value in over.items():
        out[key] = {**out[key], **value} if isinstance(value, dict) and isinstance(out.get(key), dict) else value
    return out


def run_custom_deformable(obj, *, start, goal, physics: dict | None = None, robot: str = "panda", seed: int = 0,
                          out_dir=None, config: dict | None = None, show_progress: bool = True, **env_kwargs):
    """Run the physflow pipeline on ``obj`` (a ``DeformableObject``); returns (results, run folder).

    start = (x, y, yaw) [m, rad] where it rests, goal = (x, y) [m] for its centroid; physics: the
    object's ``SimParams`` values (``dashpot_damping``, ``drag_damping``, ``ground_friction``,
    ``ground_elasticity``; PhysTwin's defaults where left out). config: ``TaskConfig`` keys over
    ``deformable_defaults()`` (e.g. ``{"oracle": {"object_particles": True}}`` for an ablation);
    env_kwargs: more ``CustomDeformableEnv`` arguments (``tolerance``, ``colour``, ``jitter``).
    """
    from physflow.run.config import validate_config
    from physflow.run.runner import run_task

    data = _merged(deformable_defaults(), dict(config or {}))
    data.update(task=CUSTOM_DEFORMABLE_TASK_ID, robot=robot, seed=seed)
    cfg = validate_config(data)
    env_kwargs = dict(env_kwargs, custom_object=obj, start=start, goal=goal, physics=physics)
    return run_task(cfg, out_dir=None if out_dir is None else Path(out_dir), show_progress=show_progress,
                    env_kwargs=env_kwargs)
