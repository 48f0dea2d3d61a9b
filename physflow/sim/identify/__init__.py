"""System identification of a spring-mass twin from observed motion (PhysTwin's two stages).

    from physflow.sim.identify import identify, IdentifyConfig, MotionObservation, ParamSpace
    result = identify(builder, observation, params=params, space=ParamSpace([...]), initial={...})

Modules: ``fit`` (stage 1, CMA-ES on the globals, and the ``identify`` driver), ``stage2``
(Adam on per-spring stiffness through ``wp.Tape``), ``tape`` and ``kernels`` (the frame tape and
its loss kernels), ``loss`` (observations and losses), ``params`` (the parameter space), ``io``
(``IdentifiedModel`` files), ``synthetic`` (a rope with hidden parameters, for recovery checks).
"""

from physflow.sim.identify.fit import DIVERGED_LOSS, IdentifyConfig, fit_globals, identify, simulate_path
from physflow.sim.identify.io import IdentifiedFormatError, IdentifiedModel
from physflow.sim.identify.loss import LossWeights, MotionObservation, ObservationError
from physflow.sim.identify.params import ParamRange, ParamSpace, StiffnessRegions
from physflow.sim.identify.stage2 import (GRADIENT_BACKENDS, STAGE2_GLOBALS, check_gradient_backend, fit_springs,
                                          frame_targets, spring_smoother)

__all__ = [
    "identify", "IdentifyConfig", "fit_globals", "fit_springs", "simulate_path", "frame_targets", "spring_smoother",
    "check_gradient_backend", "GRADIENT_BACKENDS", "STAGE2_GLOBALS", "DIVERGED_LOSS",
    "IdentifiedModel", "IdentifiedFormatError", "MotionObservation", "ObservationError", "LossWeights",
    "ParamRange", "ParamSpace", "StiffnessRegions",
]
