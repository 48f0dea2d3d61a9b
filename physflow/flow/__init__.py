"""Flow generator: from a task-solving video to an actionable 3D object flow (NovaFlow).

Stages (each a small protocol with an embedded default and a file-import variant):
video -> depth -> calibrate -> track -> ground -> select. ``ObjectFlow`` is the output.
"""

from physflow.flow.types import (
    FLOW_FORMAT_VERSION,
    OBJECT_KINDS,
    FlowFormatError,
    ObjectFlow,
    RGBDVideo,
    Tracks3D,
)

__all__ = [
    "FLOW_FORMAT_VERSION",
    "OBJECT_KINDS",
    "FlowFormatError",
    "ObjectFlow",
    "RGBDVideo",
    "Tracks3D",
]
