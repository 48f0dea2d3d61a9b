"""The NovaFlow server client against a local server speaking its protocol (``novaflow_fake``).

Jobs are answered with outputs in the server's exact formats, made from a box whose motion is
known: the flows the client's candidates give are that motion, the files it keeps read back as
artifacts give the same flows, and failed jobs, timeouts, malicious pickles, malformed outputs
and refused requests are each a named error.
"""

import base64
import json
import pickle

import numpy as np
import pytest

from novaflow_fake import FakeJob, FakeNovaFlowServer, malicious_reply, server_outputs
from novaflow_scene import box_job, table_depth
from physflow.flow.artifacts import ArtifactVideoSource
from physflow.flow.generator import FlowGenerator, FlowRequest
from physflow.flow.novaflow_client import (
    NovaFlowClient, NovaFlowJobFailed, NovaFlowOutputError, NovaFlowProtocolError, NovaFlowServerError,
    NovaFlowTimeout, UnsafePickleError, plain_loads,
)
from physflow.flow.novaflow_source import NovaFlowVideoSource

GOALS = {42: (0.08, -0.04), 43: (0.02, -0.08)}  # seed -> where the box is put


@pytest.fixture(scope="module")
def jobs():
    """Per seed: the box job (true motion) and its server outputs."""
    out = {}
    for seed, goal in GOALS.items():
        job = box_job(goal_xy=goal, seed=seed)
        obs = job.observation
        out[seed] = job, server_outputs(f"20260101_000000_{seed:08x}", job.rgb, job.depth, job.tracks, job.masks,
                                        obs.intrinsics, obs.world_to_camera, fps=job.fps)
    return out


def _request(job):
    return FlowRequest(object_name="box", object_kind="rigid", instruction="put the box down on the right",
                       reference_depth=table_depth(), observation=job.observation)


def _source(server, job, seeds=(42, 43), **kw):
    kw = {"timeout": 30.0, "poll_interval": 0.05, "request_timeout": 5.0, **kw}
    return NovaFlowVideoSource("127.0.0.1", server.port, job.observation, prompt="put the box down on the right",
                               object_prompt="box", seeds=seeds, fps=job.fps, **kw)


def test_jobs_give_the_true_motion_and_their_saved_files_import_to_the_same_flows(jobs, tmp_path):
    job = jobs[42][0]
    with FakeNovaFlowServer(lambda req: FakeJob(outputs=jobs[req["seed"]][1]), running_polls=2) as server:
        result = FlowGenerator(_source(server, job, save_dir=tmp_path / "novaflow")).generate(_request(job))
    submitted = [r for r in server.requests if r["type"] == "pipeline"]
    assert [r["seed"] for r in submitted] == [42, 43]  # submitted together, before any status poll
    assert all(r["type"] == "status" for r in server.requests[2:])
    for r in submitted:
        assert r["mode"] == "full" and r["use_veo"] is False and "last_frame" not in r
        assert r["wan_prompt"] == "put the box down on the right" and r["sam_prompt"] == "box."
        import cv2

        png = cv2.imdecode(np.frombuffer(base64.b64decode(r["first_frame"]), np.uint8), cv2.IMREAD_COLOR)
        np.testing.assert_array_equal(png[..., ::-1], job.observation.rgb)  # lossless
        intr = json.loads(r["config_file_content"])["camera_intrinsics_and_extrinsics"]["depth_intrinsics"]
        assert (intr["width"], intr["height"], intr["fx"], intr["ppx"]) == (320, 240, 300.0, 159.5)
    assert sorted(c.label for c in result.candidates) == ["seed42", "seed43"]
    for cand in result.candidates:
        truth_job = jobs[int(cand.label[4:])][0]
        kept = cand.grounding.kept_index
        assert truth_job.on_object[kept].all() and len(kept) >= 150
        err = np.linalg.norm(cand.flow.points - truth_job.tracks.points[:, kept], axis=2)[cand.flow.visible]
        assert err.max() < 1e-3
    assert result.selection["method"] == "geometric"
    # the files kept in the client's layout read back as artifacts: the same flows
    folders = sorted(p.name for p in (tmp_path / "novaflow").iterdir())
    assert folders == ["seed42", "seed43"]
    names = sorted(p.name for p in (tmp_path / "novaflow" / "seed42").iterdir())
    assert names == ["config.json", "segmentation_masks_20260101_000000_0000002a.npz",
                     "segmentation_video_20260101_000000_0000002a.mp4", "start.png",
                     "tapip3d_output_20260101_000000_0000002a.npz", "wan_output_20260101_000000_0000002a.mp4"]
    again = FlowGenerator(ArtifactVideoSource(tmp_path / "novaflow", job.observation, fps=job.fps)).generate(_request(job))
    by_label = {c.label: c for c in again.candidates}
    for cand in result.candidates:
        other = by_label[cand.label]
        np.testing.assert_array_equal(other.flow.points, cand.flow.points)
        np.testing.assert_array_equal(other.flow.visible, cand.flow.visible)
    assert again.selected == [c.label for c in again.candidates].index(result.candidates[result.selected].label)


def test_a_failed_job_rejects_its_candidate_and_all_failed_is_a_named_error(jobs):
    job = jobs[42][0]

    def answer(req):
        return FakeJob(outputs=jobs[42][1]) if req["seed"] == 42 else FakeJob(fail="CUDA out of memory")

    with FakeNovaFlowServer(answer) as server:
        result = FlowGenerator(_source(server, job)).generate(_request(job))
    failed = next(c for c in result.candidates if c.label == "seed43")
    assert failed.flow is None and failed.error.startswith("NovaFlowJobFailed: job 2")
    assert "failed on the server: CUDA out of memory" in failed.error
    with FakeNovaFlowServer(lambda req: FakeJob(fail="CUDA out of memory")) as server:
        with pytest.raises(NovaFlowJobFailed, match="no NovaFlow job gave a result: job .* CUDA out of memory"):
            FlowGenerator(_source(server, job)).generate(_request(job))
    with FakeNovaFlowServer(lambda req: FakeJob(error_result="Tapip3D processing failed")) as server:
        with pytest.raises(NovaFlowJobFailed, match="ended in error: Tapip3D processing failed"):
            list(_source(server, job, seeds=(42,)).candidates())


def test_an_unfinished_job_and_a_silent_server_are_timeouts(jobs):
    job = jobs[42][0]
    with FakeNovaFlowServer(lambda req: FakeJob(hang=True)) as server:
        with NovaFlowClient("127.0.0.1", server.port, request_timeout=5) as client:
            ids = [client.submit("AAAA", wan_prompt="p", sam_prompt="box.", seed=s) for s in (1, 2)]
            outcomes = list(client.poll_jobs(ids, timeout=0.3, poll_interval=0.05))
    assert [o.job_id for o in outcomes] == ids
    assert all(isinstance(o.error, NovaFlowTimeout) and "still running after 0.3 s" in str(o.error) for o in outcomes)
    with FakeNovaFlowServer(lambda req: FakeJob(hang=True)) as server:
        with pytest.raises(NovaFlowTimeout, match="no NovaFlow job gave a result: job .* still running after 0.2 s"):
            list(_source(server, job, timeout=0.2).candidates())
    import socket

    with socket.socket() as s:  # a port nobody answers on
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    with NovaFlowClient("127.0.0.1", port, request_timeout=0.3) as client:
        with pytest.raises(NovaFlowTimeout, match=rf"tcp://127.0.0.1:{port}: no reply to a 'status' request within 0.3 s"):
            client.status("x")


def test_a_malicious_pickle_is_refused_unrun(jobs, tmp_path):
    marker = tmp_path / "pwned"
    with FakeNovaFlowServer(lambda req: FakeJob(raw_reply=malicious_reply(f"touch {marker}"))) as server:
        with pytest.raises(UnsafePickleError, match=r"refers to posix\.system; only plain containers"):
            list(_source(server, jobs[42][0], seeds=(42,)).candidates())
    assert not marker.exists()
    with pytest.raises(UnsafePickleError, match="builtins.eval"):
        plain_loads(b"cbuiltins\neval\n(S'1+1'\ntR.")


@pytest.mark.parametrize("protocol", [3, 4, 5])
def test_plain_values_unpickle_exactly_and_garbage_is_a_protocol_error(protocol):
    value = {"status": "completed", "n": 3, "x": -2.5, "ok": True, "none": None, "raw": b"\x00\xff",
             "list": [1, (2, "three")], "set": {1, 2}, "frozen": frozenset({"a"}), "big": 2**70, "c": 1 + 2j}
    assert plain_loads(pickle.dumps(value, protocol=protocol)) == value
    with pytest.raises(NovaFlowProtocolError, match="not a readable pickle"):
        plain_loads(b"not a pickle at all")


def test_malformed_outputs_and_refused_requests_are_named_errors(jobs, tmp_path):
    job, good = jobs[42]
    no_tracker = {k: v for k, v in good.items() if not k.startswith("tapip3d")}
    escaping = dict(good, wan_video_filename="../../escaped.mp4")
    bad_b64 = dict(good, sam_segmentation="not*base64")
    for outputs, message in ((no_tracker, "the outputs have no 'tapip3d_results'"),
                             (escaping, "has the file name '../../escaped.mp4', not a plain file name"),
                             (bad_b64, "output 'sam_segmentation' .* is not valid base64")):
        with FakeNovaFlowServer(lambda req: FakeJob(outputs=outputs)) as server:
            with pytest.raises(NovaFlowOutputError, match=message):
                list(_source(server, job, seeds=(42,), save_dir=tmp_path / "kept").candidates())
    assert not (tmp_path / "escaped.mp4").exists() and not (tmp_path.parent / "escaped.mp4").exists()
    with FakeNovaFlowServer(lambda req: FakeJob(), refuse="no GPU worker available") as server:
        with pytest.raises(NovaFlowServerError, match=r"pipeline request \(seed 42\) refused: no GPU worker available"):
            list(_source(server, job, seeds=(42,)).candidates())
        with NovaFlowClient("127.0.0.1", server.port) as client:
            with pytest.raises(NovaFlowServerError, match="status of job nope: Job nope not found"):
                client.status("nope")
