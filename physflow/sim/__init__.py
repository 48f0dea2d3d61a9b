"""The PhysTwin-style spring-mass simulator: builder -> model -> state/control -> solver."""

from .builder import SpringMassBuilder
from .errors import BuilderError, SimulationDivergedError
from .model import Control, SpringMassModel, State
from .params import SimParams
from .recording import SpringMassTrajectory, TrajectoryRecorder, save_state
from .shapes import reference_rope
from .solver import Solver, register_backend

__all__ = [
    "SpringMassBuilder", "SpringMassModel", "State", "Control", "SimParams", "Solver", "register_backend",
    "reference_rope", "BuilderError", "SimulationDivergedError",
    "SpringMassTrajectory", "TrajectoryRecorder", "save_state",
]
# System identification: physflow.sim.identify (identify, IdentifyConfig, MotionObservation,
# ParamSpace, IdentifiedModel). Solver backends: physflow.sim.backends.
