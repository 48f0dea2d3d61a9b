"""The held object's observed offset (``physflow.plan.rigid.closed_loop.observed_offset``): where the
camera sees none of the held object, no offset (the plan is kept), not an error."""

import numpy as np

from physflow.plan.rigid.closed_loop import observed_offset
from physflow.plan.types import ExecutorObservation

K = np.array([[300.0, 0, 80], [0, 300.0, 60], [0, 0, 1]])


def _view(depth, mask):
    return ExecutorObservation(depth=depth, object_mask=mask, K=K, cam_to_world=np.eye(4), robot_qpos={},
                               robot_base=np.eye(4))


def _box_face():
    """A 40 x 40 px patch of an object 0.6 m ahead, a wall behind it at 1.5 m."""
    depth = np.full((120, 160), 1.5)
    mask = np.zeros((120, 160), bool)
    depth[40:80, 60:100], mask[40:80, 60:100] = 0.6, True
    return depth, mask


def test_no_offset_where_the_camera_sees_none_of_the_held_object():
    seen = _view(*_box_face())
    depth, _ = _box_face()
    hidden = _view(depth, np.zeros_like(seen.object_mask))  # the hand hides it: the mask is empty
    assert observed_offset(seen, hidden, np.eye(4)) is None
