"""Flow generator: from a task-solving video to an actionable 3D object flow (NovaFlow).

Stages (each a small protocol with an embedded default and a file-import variant):
video -> depth -> calibrate -> track -> ground -> select. ``ObjectFlow`` is the output.

Real generators plug in as candidates an external tracker already tracked (``external``):
NovaFlow's generator server (``novaflow_client``, ``novaflow_source``) or the files its client
saves (``artifacts``, formats in ``io_novaflow``). Selection by a vision-language model over an
OpenAI-compatible endpoint: ``vlm``.

Perception without the simulator's labels: ``sensor_depth`` (a stereo camera's depth errors and
its spatial filter), ``scene_clusters`` (table plane and object clusters of a point cloud),
``object_choice`` (the named object among them, lifted to a mask), ``front_part`` (a drawer:
the front of its cabinet's cluster a handle stands out of), ``mask_propagation`` (that
mask through a video), ``depth.MonocularDepthModel`` and ``calibrate.AffineDepthCalibrator``
(a monocular model's errors and the calibration that removes them), ``select_perceived`` (the
selector against a perceived target), ``video_flaws`` (a generated video's flaws).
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
