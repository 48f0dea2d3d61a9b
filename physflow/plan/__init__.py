"""Executors: flow -> robot motion (NovaFlow's "Flow Executor").

Rigid and articulated objects: Kabsch poses from the flow, antipodal grasps, IK and CasADi
trajectory optimisation (``RigidExecutor``). Deformable objects: sampling MPC (MPPI, iCEM) over
batched spring-mass rollouts with the correspondence cost (``DeformableExecutor``). CasADi and
open3d are imported only when a plan is made.
"""

from physflow.plan.cem import ICEM
from physflow.plan.costs import ChamferCost, CorrespondenceCost
from physflow.plan.correspondence import build_targets
from physflow.plan.deformable_executor import DeformableExecutor, DeformableMPCConfig, RopePlant
from physflow.plan.kabsch import kabsch, poses_from_flow, ransac_kabsch
from physflow.plan.mppi import MPPI
from physflow.plan.plan_types import ExecutorObservation, Plan, PlanningError
from physflow.plan.planner import RolloutResult, SamplingPlanner
from physflow.plan.rigid_executor import RigidExecutor, RigidExecutorSettings, execute_plan
from physflow.plan.rope_rollout import GrippedRope, RopeObservation

__all__ = [
    "RigidExecutor", "RigidExecutorSettings", "execute_plan", "ExecutorObservation", "Plan", "PlanningError",
    "kabsch", "ransac_kabsch", "poses_from_flow",
    "DeformableExecutor", "DeformableMPCConfig", "RopePlant", "GrippedRope", "RopeObservation",
    "SamplingPlanner", "RolloutResult", "MPPI", "ICEM", "CorrespondenceCost", "ChamferCost", "build_targets",
]
