"""Executors: flow -> robot motion (NovaFlow's "Flow Executor").

Rigid and articulated objects (``physflow.plan.rigid``): Kabsch poses from the flow, antipodal
grasps, IK and CasADi trajectory optimisation (``RigidExecutor``). Deformable objects
(``physflow.plan.deformable``): sampling MPC (MPPI, iCEM) over batched spring-mass rollouts with
the correspondence cost (``DeformableExecutor``). Executors take arrays and observations, never
an env. The names below load on first use (importing a settings module stays cheap); CasADi and
open3d are imported only when a plan is made.
"""

import importlib

_EXPORTS = {
    "RigidExecutor": "physflow.plan.rigid.executor", "RigidExecutorSettings": "physflow.plan.rigid.executor",
    "EeExecutor": "physflow.plan.rigid.ee",
    "ExecutorObservation": "physflow.plan.types", "Plan": "physflow.plan.types", "PlanningError": "physflow.plan.types",
    "kabsch": "physflow.plan.rigid.kabsch", "ransac_kabsch": "physflow.plan.rigid.kabsch",
    "poses_from_flow": "physflow.plan.rigid.kabsch",
    "DeformableExecutor": "physflow.plan.deformable.executor", "RopePlant": "physflow.plan.deformable.executor",
    "DeformableMPCConfig": "physflow.plan.deformable.settings",
    "GrippedRope": "physflow.plan.deformable.rope_rollout", "RopeObservation": "physflow.plan.deformable.rope_rollout",
    "SamplingPlanner": "physflow.plan.deformable.planner", "PlannerSettings": "physflow.plan.deformable.planner",
    "RolloutResult": "physflow.plan.deformable.planner",
    "MPPI": "physflow.plan.deformable.mppi", "ICEM": "physflow.plan.deformable.cem",
    "CorrespondenceCost": "physflow.plan.deformable.costs", "ChamferCost": "physflow.plan.deformable.costs",
    "build_targets": "physflow.plan.deformable.correspondence",
}
__all__ = list(_EXPORTS)


def __getattr__(name: str):
    if name not in _EXPORTS:
        raise AttributeError(f"module 'physflow.plan' has no attribute {name!r}")
    return getattr(importlib.import_module(_EXPORTS[name]), name)
