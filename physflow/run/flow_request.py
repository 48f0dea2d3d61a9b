"""The flow generator's request for a task env's episode: the object, the first frame, the target.

With the oracle switches on, it is ``physflow.flow.task_video.task_request``: the object's mask
from the renderer's segmentation (``grounding``), the target region from the true goal
(``selector_goal``), the table height from the task (``table_height``), robot pixels left out of
calibration by the renderer's robot labels (``robot_hidden``), the renderer's exact depth as the
reference for calibration (``sensor_depth``).
"""

from __future__ import annotations


def flow_request(env, frame, truths):
    """The :class:`physflow.flow.generator.FlowRequest` of ``env``'s episode seen in ``frame``
    (a ``physflow.tasks.camera.CameraFrame``), reading only the truths ``truths`` allows."""
    from physflow.flow.task_video import task_request

    for name in ("grounding", "selector_goal", "table_height", "robot_hidden", "sensor_depth"):
        truths.require(name, "the flow request")
    return task_request(env, frame)
