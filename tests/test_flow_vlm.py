"""VLM selection against a local HTTP server answering in the chat-completions format.

The selector must pick the candidate the model names, keep its reason, and let the geometric
selector decide (logging why) when the model refuses, fails, times out or talks nonsense.
"""

import base64
import logging

import numpy as np
import pytest

from chat_fake import ChatCompletionsServer
from novaflow_scene import K, E, box_job, table_depth
from physflow.flow.external import TrackedCandidate
from physflow.flow.generator import FlowGenerator, FlowRequest
from physflow.flow.io_novaflow import DepthImage, TrackerResult
from physflow.flow.select import GeometricSelector, TargetRegion
from physflow.flow.vlm import ChatCompletionsClient, VLMSelector, build_vlm_prompt, parse_vlm_choice, parse_vlm_reply

INSTRUCTION = "put the box down on the right"


def _tracked(label, job):
    """The box job's true tracks as an external tracker's result in the world frame, scale 1."""
    result = TrackerResult(job.tracks, np.repeat(K[None], job.tracks.frame_count, 0),
                           np.repeat(E[None], job.tracks.frame_count, 0), job.masks.shape[1:],
                           DepthImage(table_depth(), K))
    return TrackedCandidate(label, "test", tracker=result, masks=job.masks)


class _Source:
    def __init__(self, candidates):
        self.items = candidates

    def candidates(self):
        yield from self.items


@pytest.fixture(scope="module")
def scene():
    """Two box motions (the geometric selector prefers #0: it ends on the target), a request."""
    right, wrong = box_job(goal_xy=(0.08, -0.04), seed=0), box_job(goal_xy=(-0.12, 0.08), seed=1)
    gen = FlowGenerator(video=None)
    target = TargetRegion(right.tracks.points[-1][right.on_object], radius=0.02)
    request = FlowRequest(object_name="box", object_kind="rigid", instruction=INSTRUCTION,
                          reference_depth=table_depth(), observation=right.observation, target=target)
    flows = [gen.extract(_tracked(n, j), request).flow for n, j in (("right", right), ("wrong", wrong))]
    return right, wrong, request, flows


def test_prompt_and_reply_parsing():
    prompt = build_vlm_prompt(INSTRUCTION, 3)
    assert "#0 to #2" in prompt and INSTRUCTION in prompt and "CHOICE: <number>" in prompt
    assert parse_vlm_choice("I think CHOICE: #2", 3) == 2 and parse_vlm_choice("1", 3) == 1
    for bad in ("CHOICE: 7", "no idea", "0 or 1"):
        with pytest.raises(ValueError):
            parse_vlm_choice(bad, 3)
    assert parse_vlm_reply("CHOICE: 1\nREASON: it lands  on\nthe saucer.", 2) == (1, "it lands on the saucer.")
    assert parse_vlm_reply("Candidate #1, because it stays upright.", 2) == (1, "Candidate #1, because it stays upright.")


def test_the_vlm_picks_the_candidate_it_names_and_sees_every_numbered_image(scene, tmp_path, monkeypatch):
    right, wrong, request, flows = scene
    assert GeometricSelector().select(flows, request).index == 0
    with ChatCompletionsServer() as ep:
        ep.answer = ("text", "CHOICE: 1\nREASON: the box ends where the robot can reach it.")
        client = ChatCompletionsClient(ep.url, "test-vlm", api_key="sk-test", timeout=10)
        selection = VLMSelector(client, tmp_path / "vlm").select(flows, request)
    assert (selection.index, selection.method, selection.fallback) == (1, "vlm", None)
    assert selection.reason == "the box ends where the robot can reach it."
    best, scores = selection  # unpacks as (best index, scores)
    assert best == 1 and scores[0].plausible and not scores[1].plausible
    (sent,) = ep.requests
    assert sent["path"] == "/v1/chat/completions" and sent["auth"] == "Bearer sk-test"
    assert sent["body"]["model"] == "test-vlm"
    parts = sent["body"]["messages"][0]["content"]
    assert parts[0] == {"type": "text", "text": build_vlm_prompt(INSTRUCTION, 2)}
    images = [base64.b64decode(p["image_url"]["url"].removeprefix("data:image/png;base64,")) for p in parts[1:]]
    assert images == [(tmp_path / "vlm" / f"vlm_{i}.png").read_bytes() for i in range(2)] and images[0] != images[1]


@pytest.mark.parametrize("answer, why", [
    (("text", "They all look fine to me."), "no single candidate number"),
    (("text", "CHOICE: 5"), "candidate 5 is out of range 0..1"),
    (("refusal", "I can't help with that."), "test-vlm refused: I can't help with that."),
    (("status", 500), "HTTP 500"),
    (("raw", b"<html>gateway</html>"), "not a chat-completions answer"),
    (("sleep", 1.0), "no answer within 0.3 s"),
])
def test_nonsense_refusal_errors_and_timeouts_fall_back_on_the_geometric_choice(scene, answer, why, caplog):
    right, wrong, request, flows = scene
    with ChatCompletionsServer() as ep:
        ep.answer = answer
        client = ChatCompletionsClient(ep.url, "test-vlm", timeout=0.3)
        with caplog.at_level(logging.WARNING, logger="physflow.flow.vlm"):
            selection = VLMSelector(client).select(flows, request)
    assert (selection.index, selection.method) == (0, "geometric") and why in selection.fallback
    assert ep.requests[0]["auth"] is None  # no key configured: no header
    assert any(why in r.getMessage() and "geometric selector decides" in r.getMessage() for r in caplog.records)


def test_the_generator_records_the_vlm_choice_by_candidate_index(scene, tmp_path):
    right, wrong, request, _ = scene
    candidates = [_tracked("wrong", wrong), TrackedCandidate("failed", "test", error="job failed"),
                  _tracked("right", right)]
    with ChatCompletionsServer() as ep:
        ep.answer = ("text", "CHOICE: 0\nREASON: #0 it is.")
        selector = VLMSelector(ChatCompletionsClient(ep.url, "m"), tmp_path / "vlm")
        result = FlowGenerator(_Source(candidates), selector=selector, image_dir=tmp_path / "img").generate(request)
    assert result.selected == 0 and result.candidates[1].error == "job failed"
    assert result.selection == {"method": "vlm", "choice": 0, "reason": "#0 it is.", "fallback": None}
    geometric = FlowGenerator(_Source(candidates)).generate(request)
    assert geometric.selected == 2 and geometric.selection["method"] == "geometric"


def test_the_geometric_selector_takes_what_its_constructor_leaves_unset_from_the_request(scene):
    right, wrong, request, flows = scene
    scores = GeometricSelector().select(flows, request).scores  # the request's target
    assert scores[0].plausible and any("target" in r for r in scores[1].reasons)
    assert all(s.target == 0.0 for s in GeometricSelector().select(flows).scores)  # no request: no target
    high = GeometricSelector(table_height=0.05).select(flows, request)  # the constructor's table wins
    assert all(any("penetration" in r for r in s.reasons) for s in high.scores)
    assert high.reason.startswith("lowest plausibility cost") and high.method == "geometric"
