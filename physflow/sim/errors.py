"""Errors raised by the simulator."""


class BuilderError(ValueError):
    """Invalid input to ``SpringMassBuilder`` (the message names the argument and the value)."""


class SimulationDivergedError(RuntimeError):
    """A simulation produced non-finite values or speeds beyond ``SimParams.max_speed``.

    Attributes:
        frame: index of the frame (counted from the start of the ``simulate`` call) that failed.
        particles: indices (world-major, flat) of the first offending particles.
    """

    def __init__(self, message: str, *, frame: int, particles: list[int]):
        super().__init__(message)
        self.frame = frame
        self.particles = particles
