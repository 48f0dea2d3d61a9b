"""Checks of a validated ``TaskConfig`` beyond types and ranges (``physflow.run.config`` raises
``ConfigError`` with the lines they return, each ``<dotted key>: <what is wrong>``):

* keys the run would ignore: a ``rigid`` key of the other executor (``approach_height`` with
  ``trajopt``, ``follow_steps`` with ``ee``, ...), a ``rigid`` section for the rope, a
  ``deformable`` one for a rigid task, ``goal.keyframes`` for the rope, ``goal.shape`` for a
  task other than RopeToShape, ``flow.file`` without ``flow.source: file``;
* the files a config names, read now rather than after the env's 30-45 s setup: ``flow.file``
  must be a readable ``ObjectFlow`` of the task's kind, ``goal.keyframes`` a ``.npy`` of rigid
  transforms.
"""

from __future__ import annotations

from pathlib import Path
from typing import Optional

import numpy as np

from physflow.tasks import SHAPE_TASK_ID, TASK_OBJECT_KINDS

__all__ = ["rigid_key_condition", "inapplicable_keys", "flow_file_problems", "keyframes_problems"]

_EE_ONLY = ("approach_height", "steps_per_waypoint", "mirror_cloud")
_TRAJOPT_ONLY = ("side_grasp_fallback", "more_grasps_fallback", "follow_steps", "held_object",
                 "held_object_margin", "look_pose")  # and every trajopt_* weight
_TRAJOPT_RELEASING = ("replan_after_grasp", "checkpoint_at")


def rigid_key_condition(key: str, rigid) -> Optional[str]:
    """None if ``rigid.<key>`` is read with this ``RigidConfig``'s executor, else what it needs."""
    trajopt, release = rigid.executor == "trajopt", rigid.release_at_end
    if key in _EE_ONLY:
        return None if not trajopt else "executor: ee"
    if key == "settle_steps":  # trajopt holds the final pose this long when it does not release
        return None if not trajopt or not release else "executor: ee, or release_at_end: false"
    if key.startswith("trajopt_") or key in _TRAJOPT_ONLY:
        return None if trajopt else "executor: trajopt"
    if key in _TRAJOPT_RELEASING:
        return None if trajopt and release else "executor: trajopt with release_at_end: true"
    return None


def inapplicable_keys(cfg) -> list[str]:
    """One line per key given in ``cfg`` (a ``TaskConfig``) that its task or executor ignores."""
    found = []
    if TASK_OBJECT_KINDS[cfg.task] == "deformable":
        found += [f"rigid.{k}: the {cfg.task} task runs the deformable executor; remove the rigid section"
                  for k in sorted(cfg.rigid.model_fields_set)]
        if "keyframes" in cfg.goal.model_fields_set:
            found.append(f"goal.keyframes: rigid object poses, but {cfg.task} moves a rope")
        from physflow.run.oracle import resolved_switches

        d, truth = cfg.deformable, resolved_switches(cfg)["rope_particles"]
        if d.twin == "identified" and (d.plant != "volumetric" or truth):
            found.append(f"deformable.twin: identified: the twin of the perceived rope exists only with "
                         f"deformable.plant: volumetric and oracle.rope_particles: false (this config: plant "
                         f"{d.plant}, rope_particles {str(truth).lower()})")
        if d.taut_pull_ends == 2 and not d.release_at_end:
            found.append("deformable.taut_pull_ends: 2 re-grasps the other end after the release; it needs "
                         "deformable.release_at_end: true (this config: false)")
    else:
        found += [f"deformable.{k}: the {cfg.task} task runs the rigid executor; remove the deformable section"
                  for k in sorted(cfg.deformable.model_fields_set)]
        r = cfg.rigid
        for k in sorted(r.model_fields_set):
            need = rigid_key_condition(k, r)
            if need is not None:
                found.append(f"rigid.{k}: applies only with rigid.{need} (this config: executor {r.executor}, "
                             f"release_at_end {str(r.release_at_end).lower()}); remove it")
    if "shape" in cfg.goal.model_fields_set and cfg.task != SHAPE_TASK_ID:
        found.append(f"goal.shape: read only by {SHAPE_TASK_ID} (this config: {cfg.task}); remove it")
    if "file" in cfg.flow.model_fields_set and cfg.flow.source != "file":
        found.append(f"flow.file: read only with flow.source: file (this config: {cfg.flow.source})")
    return found


def flow_file_problems(path: Path, task: str) -> list[str]:
    """[] if ``path`` is a readable ``ObjectFlow`` that ``task`` can execute, else the reason."""
    from physflow.flow.types import FlowFormatError, ObjectFlow

    try:
        flow = ObjectFlow.load(path)
    except FlowFormatError as err:
        return [f"flow.file: {err}"]
    kind = TASK_OBJECT_KINDS[task]
    if (flow.object_kind == "deformable") != (kind == "deformable"):
        want = "a deformable" if kind == "deformable" else "a rigid or articulated"
        return [f"flow.file: {path} holds a {flow.object_kind} flow of {flow.object_name!r}; {task} needs {want} one"]
    return []


def keyframes_problems(path: Path) -> list[str]:
    """[] if ``path`` is a ``.npy`` of (M >= 1, 4, 4) finite rigid transforms, else the reason."""
    with open(path, "rb") as fh:
        head = fh.read(6)
    if head != b"\x93NUMPY":
        return [f"goal.keyframes: {path}: not a .npy file (it starts with {head!r})"]
    try:
        poses = np.load(path, allow_pickle=False)
    except (OSError, ValueError, EOFError) as err:
        return [f"goal.keyframes: {path}: not a readable .npy file ({err})"]
    if poses.ndim != 3 or poses.shape[1:] != (4, 4) or len(poses) == 0 or poses.dtype.kind not in "iuf":
        return [f"goal.keyframes: {path}: expected (M >= 1, 4, 4) poses of numbers, got {poses.dtype} "
                f"of shape {poses.shape}"]
    poses = poses.astype(np.float64)
    rot = poses[:, :3, :3]
    ortho = np.abs(rot @ rot.transpose(0, 2, 1) - np.eye(3)).max(axis=(1, 2))
    bottom = np.abs(poses[:, 3] - [0.0, 0.0, 0.0, 1.0]).max(axis=1)
    bad = ~np.isfinite(poses).all(axis=(1, 2)) | ~(ortho <= 1e-4) | ~(bottom <= 1e-9)
    if bad.any():
        return [f"goal.keyframes: {path}: pose {int(np.argmax(bad))} is not a finite rigid transform "
                "(orthonormal rotation, last row 0 0 0 1)"]
    return []
