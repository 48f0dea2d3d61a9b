"""Selection without the true goal: a wrong-way candidate, one that stops mid-air and one that
starts elsewhere are rejected against the perceived target region alone (no goal pose)."""

import numpy as np

from physflow.flow.candidates import rigid_candidates, skip_ahead
from physflow.flow.generator import FlowRequest
from physflow.flow.select import TargetRegion
from physflow.flow.select_perceived import PerceivedSelector
from physflow.flow.types import ObjectFlow

CUP_START = np.array([-0.05, -0.12, 0.0])
SAUCER = np.array([0.05, 0.12, 0.012])  # the saucer's top centre, as the camera found it


def _cup_cloud(rng):
    a = rng.uniform(np.pi, 2 * np.pi, 300)  # the half facing the camera
    z = rng.uniform(0.0, 0.085, 300)
    return np.stack([0.034 * np.cos(a), 0.034 * np.sin(a), z], 1)


def _pose(p):
    out = np.eye(4)
    out[:3, 3] = p
    return out


def _flow(poses, local, label):
    pts = np.einsum("tij,kj->tki", poses[:, :3, :3], local) + poses[:, None, :3, 3]
    return ObjectFlow(pts.astype(np.float32), np.ones(pts.shape[:2], bool), 12.0, "cup", "rigid", label)


def _request(observed):
    # the perceived target: the observed cup moved so its base sits on the saucer's top
    target = TargetRegion(observed - CUP_START + SAUCER, radius=0.02)
    return FlowRequest("cup", "rigid", "place the cup on the saucer", np.zeros((2, 2)), table_height=0.0,
                       target=target, object_points=observed)


def test_selector_rejects_wrong_way_stopped_and_misplaced_candidates():
    rng = np.random.default_rng(0)
    local = _cup_cloud(rng)
    observed = local + CUP_START
    start, goal = _pose(CUP_START), _pose(SAUCER)
    via = [_pose(CUP_START + [0, 0, 0.12]), _pose(SAUCER + [0, 0, 0.12])]
    motions = rigid_candidates(start, goal, via, 31, count=2, implausible=("wrong_way", "jump"), seed=1)
    flows = [_flow(m.object_poses, local, m.label) for m in motions]
    natural = motions[0].object_poses
    stopped = natural[:20]  # the video ends mid-carry, the cup still moving
    flows.append(_flow(np.concatenate([stopped[:1].repeat(11, 0), stopped]), local, "stopped"))
    backwards = natural[::-1]  # starts on the saucer: not where the cup was seen
    flows.append(_flow(backwards, local, "backwards"))
    still = np.repeat(start[None], 31, 0)  # nothing moves
    flows.append(_flow(still, local, "still"))
    best, scores = PerceivedSelector().select(flows, _request(observed))
    by_label = {f.source: s for f, s in zip(flows, scores)}
    assert flows[best].source in ("natural-0", "natural-1")
    assert by_label["natural-0"].plausible and by_label["natural-1"].plausible
    assert not by_label["wrong_way"].plausible and any(r.startswith("target") for r in by_label["wrong_way"].reasons)
    assert not by_label["jump"].plausible and any(r.startswith("acceleration") for r in by_label["jump"].reasons)
    assert any(r.startswith("end_speed") for r in by_label["stopped"].reasons)
    assert any(r.startswith("start") for r in by_label["backwards"].reasons)
    assert any(r.startswith("travel") for r in by_label["still"].reasons)
    # the natural candidates end on the perceived target, at rest
    assert by_label["natural-0"].target == 0.0 and by_label["natural-0"].end_speed < 0.05


def test_without_a_plausible_candidate_the_least_implausible_is_chosen():
    rng = np.random.default_rng(1)
    local = _cup_cloud(rng)
    start = _pose(CUP_START)
    wrong = rigid_candidates(start, _pose(SAUCER), [], 31, count=1, implausible=("wrong_way",), seed=2)[1]
    jumpy = skip_ahead(wrong.object_poses, np.random.default_rng(3))
    flows = [_flow(jumpy, local, "jumpy wrong way"), _flow(wrong.object_poses, local, "wrong way")]
    best, scores = PerceivedSelector().select(flows, _request(local + CUP_START))
    assert not any(s.plausible for s in scores) and best == 1 and scores[1].cost < scores[0].cost
