"""Run the physflow pipeline on your own rigid object in ``PhysflowCustomRigid-v1``.

The scene is the shared physflow scene (table, cameras, Panda or Spot) with one
``physflow.sim.objects.RigidObject`` standing on the table at ``start`` = (x, y, yaw) and a goal
pose ``goal`` = (x, y, z, yaw) [m, rad] for its base frame (``physflow.tasks.custom_rigid``).

>>> obj = rigid_from_mesh("bracket.obj")
>>> results, folder = run_custom_rigid(obj, start=(-0.05, -0.12, 0.3), goal=(0.05, 0.12, 0.0, 0.3))
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from physflow.tasks import CUSTOM_TASK_ID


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
