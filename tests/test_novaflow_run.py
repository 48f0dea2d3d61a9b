"""`physflow run` on the place-cup task (Panda) with flow.source: novaflow, then artifacts + a VLM.

A local server speaking NovaFlow's protocol answers each job from outputs in the server's exact
formats, made by physflow's own embedded generator in the same scene (rendered candidate
videos, LK tracks lifted with the rendered depth, segmentation masks): the flow it converts must
move the cup to the task's goal, and the run must succeed. The files the run keeps in
``novaflow/`` then feed ``flow.source: artifacts`` with a VLM (a local chat-completions server)
told to pick the candidate the default (perceived) selector did not.
"""

import json

import numpy as np
import pytest

from chat_fake import ChatCompletionsServer
from novaflow_fake import FakeJob, FakeNovaFlowServer, server_outputs
from physflow.cli import main

pytestmark = [pytest.mark.slow, pytest.mark.render]

CUP = """
task: PhysflowPlaceCup-v1
robot: panda
seed: 0
camera: {width: 240, height: 180}
flow: {fps: 8.0, track_grid: 16}
execution: {video: false}
"""
FRAMES, SEEDS = 21, (42, 43)


@pytest.fixture(scope="module")
def generated(tmp_path_factory):
    """Per job seed: the server outputs of one embedded candidate video; the task's goal shift."""
    from physflow.flow.task_video import ImaginedTaskVideoSource
    from physflow.flow.track import LucasKanadeTracker
    from physflow.run.config import load_config
    from physflow.run.runner import make_env

    path = tmp_path_factory.mktemp("cfg") / "cup.yaml"
    path.write_text(CUP)
    cfg = load_config(path)
    env = make_env(cfg)
    try:
        env.reset(seed=cfg.seed)
        spec = env.unwrapped.task_spec()
        source = ImaginedTaskVideoSource(env, frame_count=FRAMES, fps=8.0, count=len(SEEDS), seed=cfg.seed)
        outputs = {}
        for seed, motion in zip(SEEDS, source.motions()):
            video = source.render(motion)
            masks = video.object_mask(spec.object_name)
            tracks = LucasKanadeTracker(grid=16).track(video, video.depth, masks[0], support_masks=masks)
            outputs[seed] = server_outputs(f"20260101_000000_{seed:08x}", video.rgb, video.depth, tracks, masks,
                                           video.intrinsics, video.world_to_camera, fps=8.0, depth_scale=1.2)
        shift = spec.goal.goal.position - spec.goal.start.position
    finally:
        env.close()
    return outputs, np.asarray(shift, dtype=np.float64)


def _run(tmp_path, flow: str, name: str) -> tuple[dict, object]:
    cfg = tmp_path / f"{name}.yaml"
    cfg.write_text(CUP.replace("flow: {fps: 8.0, track_grid: 16}", flow))
    out = tmp_path / "runs" / name
    assert main(["run", str(cfg), "--out", str(out), "--no-progress"]) == 0
    return json.loads((out / "results.json").read_text()), out


def test_every_failed_job_is_a_video_failure(generated, tmp_path):
    with FakeNovaFlowServer(lambda req: FakeJob(fail="CUDA out of memory")) as server:
        results, out = _run(tmp_path, f"flow: {{source: novaflow, fps: 8.0, novaflow: {{host: 127.0.0.1, port: "
                                      f"{server.port}, candidates: 2, poll_interval: 0.1}}}}", "failed")
    assert results["failure_class"] == "video" and not results["success"]
    assert "no NovaFlow job gave a result" in results["message"] and "CUDA out of memory" in results["message"]
    assert results["candidates"] == [] and results["selection"] is None


def test_run_with_the_server_then_with_its_files_and_a_vlm(generated, tmp_path):
    from physflow.flow.types import ObjectFlow

    outputs, goal_shift = generated
    with FakeNovaFlowServer(lambda req: FakeJob(outputs=outputs[req["seed"]])) as server:
        results, out = _run(tmp_path, f"flow: {{source: novaflow, fps: 8.0, novaflow: {{host: 127.0.0.1, port: "
                                      f"{server.port}, candidates: 2, poll_interval: 0.1}}}}", "novaflow")
    sent = [r for r in server.requests if r["type"] == "pipeline"]
    assert [r["seed"] for r in sent] == list(SEEDS) and all(r["sam_prompt"] == "cup." for r in sent)
    assert results["success"] and results["failure_class"] is None, results["message"]
    assert [c["label"] for c in results["candidates"]] == ["seed42", "seed43"]
    assert all(c["error"] is None for c in results["candidates"])
    chosen = results["selection"]["choice"]
    assert results["selection"]["method"] == "perceived"  # PlaceCup's default: the selector without the true goal
    flow = ObjectFlow.load(out / "flows" / f"candidate_{results['selected_flow']:02d}.npz")
    assert flow.source == f"novaflow:seed{SEEDS[chosen]}"
    moved = np.nanmedian(flow.points[-1][flow.visible[-1]] - flow.points[0][flow.visible[-1]], axis=0)
    np.testing.assert_allclose(moved, goal_shift, atol=0.01)  # the cup's motion to the goal, recovered
    kept = out / "novaflow"
    assert sorted(p.name for p in kept.iterdir()) == ["seed42", "seed43"]

    other = 1 - chosen
    with ChatCompletionsServer() as chat:
        chat.answer = ("text", f"CHOICE: {other}\nREASON: the cup is set down gently.")
        results2, out2 = _run(tmp_path, f"flow: {{source: artifacts, artifacts: {kept}, fps: 8.0, selector: vlm, "
                                         f"vlm: {{base_url: '{chat.url}', model: test-vlm, api_key_env: null}}}}", "vlm")
    assert len(chat.requests) == 1
    assert results2["selection"] == {"method": "vlm", "choice": other, "reason": "the cup is set down gently.",
                                     "fallback": None}
    assert [c["label"] for c in results2["candidates"]] == ["seed42", "seed43"]
    assert results2["success"], results2["message"]
    same = ObjectFlow.load(out2 / "flows" / f"candidate_{chosen:02d}.npz")
    np.testing.assert_array_equal(same.points, ObjectFlow.load(out / "flows" / f"candidate_{chosen:02d}.npz").points)
