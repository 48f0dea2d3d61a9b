"""The deformable MPC's settings (``DeformableMPCConfig``): the one home of its defaults, which
the task config's ``deformable`` section (``physflow.run.config``) takes too."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from physflow.plan.deformable.gripper import GripperSpec


@dataclass(frozen=True, kw_only=True)
class DeformableMPCConfig:
    """Tuning of the deformable MPC (mjpc keeps these in settings, not in code).

    Attributes:
        planner: ``"mppi"`` or ``"icem"``.
        cost: ``"correspondence"`` (NovaFlow eq. 3) or ``"chamfer"`` (to the final flow shape).
        num_samples: K, rollouts per iteration (= batched worlds).
        iterations: sampling iterations per MPC step.
        horizon: MPC steps planned ahead.
        frames_per_step: simulator frames per MPC step.
        max_step: bound on each TCP displacement component per step [m].
        max_step_z: bound on the vertical one [m] (None: ``max_step``). A smaller vertical
            bound (and noise) keeps the TCP height from drifting where the cost barely sees it.
        yaw: plan a yaw change per step too (action = dx, dy, dz, dyaw).
        max_yaw_step: bound on the yaw change per step [rad].
        workspace_low, workspace_high: box the TCP stays in [m]; its z range is the height bound.
        noise_scale: MPPI noise sigma / iCEM initial std, as a fraction of the action bounds.
        temperature: MPPI temperature (relative to the cost spread).
        noise_kind: MPPI noise (``"white"``, ``"piecewise"``, ``"filtered"``).
        beta: iCEM noise colour.
        chamfer_terminal_only: score Chamfer on the last horizon step only.
        action_weight: weight of sum ||a||^2 [1/m^2 x cost units] (0: none).
        association, max_distance, offset_correct, grasp_particle: see ``build_targets``.
        gripper: gripper geometry.
        extra_steps: steps planned after the flow ends (holding its last frame).
        release_at_end: open the gripper after the last step.
        seed: planner seed.
    """

    planner: str = "mppi"
    cost: str = "correspondence"
    num_samples: int = 32
    iterations: int = 3
    horizon: int = 5
    frames_per_step: int = 3
    max_step: float = 0.03
    max_step_z: float | None = None
    yaw: bool = False
    max_yaw_step: float = 0.2
    workspace_low: tuple[float, float, float] = (-1.0, -1.0, 0.0)
    workspace_high: tuple[float, float, float] = (1.0, 1.0, 0.5)
    noise_scale: float = 0.5
    temperature: float = 0.1
    noise_kind: str = "filtered"
    beta: float = 2.0
    chamfer_terminal_only: bool = False
    action_weight: float = 0.0
    association: str = "nearest"
    max_distance: float = 0.02
    offset_correct: bool = True
    grasp_particle: int | None = None
    gripper: GripperSpec = field(default_factory=GripperSpec)
    extra_steps: int = 0
    release_at_end: bool = False
    seed: int = 0

    def __post_init__(self):
        if self.planner not in ("mppi", "icem"):
            raise ValueError(f"DeformableMPCConfig.planner must be 'mppi' or 'icem', got {self.planner!r}")
        if self.cost not in ("correspondence", "chamfer"):
            raise ValueError(f"DeformableMPCConfig.cost must be 'correspondence' or 'chamfer', got {self.cost!r}")
        for name in ("num_samples", "iterations", "horizon", "frames_per_step"):
            if int(getattr(self, name)) < 1:
                raise ValueError(f"DeformableMPCConfig.{name} must be >= 1, got {getattr(self, name)}")
        if not self.max_step > 0:
            raise ValueError(f"DeformableMPCConfig.max_step must be > 0, got {self.max_step}")
        if self.max_step_z is not None and not self.max_step_z > 0:
            raise ValueError(f"DeformableMPCConfig.max_step_z must be > 0 or None, got {self.max_step_z}")
        low, high = np.asarray(self.workspace_low, float), np.asarray(self.workspace_high, float)
        if low.shape != (3,) or high.shape != (3,) or np.any(low >= high):
            raise ValueError(f"DeformableMPCConfig.workspace_low {self.workspace_low} must be 3 values below "
                             f"workspace_high {self.workspace_high}")

    @property
    def action_dim(self) -> int:
        return 4 if self.yaw else 3
