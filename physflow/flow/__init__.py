"""Flow generator: from a task-solving video to an actionable 3D object flow (NovaFlow).

Stages (each a small protocol with an embedded default and a file-import variant):
video -> depth -> calibrate -> track -> ground -> select. ``ObjectFlow`` is the output.

Real generators plug in as candidates an external tracker already tracked (``external``):
NovaFlow's generator server (``novaflow_client``, ``novaflow_source``) or the files its client
saves (``artifacts``, formats in ``io_novaflow``). Selection by a vision-language model over an
OpenAI-compatible endpoint: ``vlm``.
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
