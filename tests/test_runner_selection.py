"""The runner's failure class for the selected flow candidate (NovaFlow's video / tracking)."""

import numpy as np

from physflow.flow.generator import CandidateResult, FlowResult
from physflow.flow.select import GeometricSelector
from physflow.flow.types import ObjectFlow
from physflow.run.runner import selection_failure


def _lifted_block(n_tracks: int, seed: int, frames: int = 20, jump: float = 0.0) -> ObjectFlow:
    """Tracks on a 4 cm block lifted 10 cm at a constant rate (smooth, rigid, above the table),
    teleported ``jump`` m sideways half-way."""
    rng = np.random.default_rng(seed)
    base = rng.uniform(-0.02, 0.02, (n_tracks, 3)) + [0.0, 0.0, 0.03]
    lift = np.linspace(0.0, 0.10, frames)[:, None, None] * np.array([0.0, 0.0, 1.0])
    lift[frames // 2:, :, 0] += jump
    return ObjectFlow(points=(base[None] + lift).astype(np.float32), visible=np.ones((frames, n_tracks), bool),
                      fps=10.0, object_name="block", object_kind="rigid", source="test")


def _result(flows, labels_plausible):
    best, scores = GeometricSelector(table_height=0.0).select(flows)
    cands = [CandidateResult(label, ok, flow=f, score=s)
             for (label, ok), f, s in zip(labels_plausible, flows, scores)]
    return FlowResult(flows[best], best, cands)


def test_natural_candidate_passing_the_checks_is_no_failure():
    result = _result([_lifted_block(200, 0), _lifted_block(180, 1)], [("natural-0", True), ("natural-1", True)])
    assert selection_failure(result)[0] is None


def test_a_natural_flow_missing_a_check_is_still_executed():
    # Both natural flows teleport (acceleration check): the cheaper one is executed.
    result = _result([_lifted_block(200, 0, jump=0.2), _lifted_block(200, 1, jump=0.3)],
                     [("natural-0", True), ("natural-1", True)])
    assert result.selected == 0 and not result.candidates[0].score.plausible
    assert selection_failure(result) == (None, "selected candidate #0 (natural-0)")
    # One that kept 2 of the 300 tracks another kept is flagged, and still the cheapest natural
    # one: executed (a rigid executor then fails it as tracking: too few points for Kabsch).
    result = _result([_lifted_block(2, 0), _lifted_block(300, 1, jump=0.2)],
                     [("natural-0", True), ("teleport", False)])
    assert result.selected == 0 and "kept 2 tracks" in "; ".join(result.candidates[0].score.reasons)
    assert selection_failure(result)[0] is None


def test_selected_implausible_video_is_a_video_failure():
    result = _result([_lifted_block(200, 0)], [("teleport", False)])
    assert selection_failure(result)[0] == "video"
