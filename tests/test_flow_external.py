"""Externally tracked candidates (the NovaFlow server's formats) placed in the robot's world.

The outputs are written exactly as the server writes them, from a box whose true motion is
known (``novaflow_scene``), with a depth model that is off in scale and reconstructs in its own
world frame; the conversion must give back the true tracks.
"""

import base64

import numpy as np
import pytest

from novaflow_fake import INFERENCE_RES, server_outputs, tracker_camera
from novaflow_scene import box_job, table_depth
from physflow.flow import FlowFormatError
from physflow.flow.artifacts import ArtifactVideoSource, artifact_folders, tracked_candidate
from physflow.flow.generator import FlowGenerator, FlowRequest
from physflow.flow.novaflow_source import output_files


JOB = "20260101_000000_0badc0de"  # the server's job id format


def _request(job):
    return FlowRequest(object_name="box", object_kind="rigid", instruction="move the box",
                       reference_depth=table_depth(), observation=job.observation)


def _outputs(job, **kw):
    obs = job.observation
    return server_outputs(JOB, job.rgb, job.depth, job.tracks, job.masks, obs.intrinsics, obs.world_to_camera,
                          fps=job.fps, **kw)


@pytest.fixture(scope="module")
def box():
    """One box job and its server outputs (depth 1.3x too far, the default tracker frame)."""
    job = box_job()
    return job, _outputs(job, depth_scale=1.3)


def _candidate(outputs, masks_key="sam_segmentation"):
    files = output_files(outputs, "job")
    return tracked_candidate("c", "test", files["tapip3d_results"][1], files[masks_key][1], fps=8.0)


def _check_recovers(job, result, min_kept=150, atol=1e-3):
    assert result.error is None, result.error
    kept = result.grounding.kept_index
    assert job.on_object[kept].all() and len(kept) >= min_kept
    truth = job.tracks.points[:, kept]
    vis = result.flow.visible
    assert vis[0].all() and np.array_equal(vis, result.flow.visible & job.tracks.visible[:, kept])
    err = np.linalg.norm(result.flow.points - truth, axis=2)[vis]
    assert err.max() < atol, err.max()


@pytest.mark.parametrize("depth_scale, frame_seed", [(1.3, None), (0.7, 5)])
def test_tracks_in_the_depth_models_scale_and_frame_come_back_to_the_true_motion(box, depth_scale, frame_seed):
    job, outputs = box
    if frame_seed is not None:
        outputs = _outputs(job, depth_scale=depth_scale, tracker_world=tracker_camera(frame_seed))
    cand = _candidate(outputs)
    assert cand.tracker.image_size == INFERENCE_RES and cand.masks.shape[1:] == INFERENCE_RES
    result = FlowGenerator(video=None).extract(cand, _request(job))
    assert result.calibration.scale == pytest.approx(1 / depth_scale, rel=2e-3)
    _check_recovers(job, result)
    assert result.flow.source == "test:c" and result.flow.object_name == "box"


def test_full_resolution_masks_are_mapped_onto_the_tracker_frames(box):
    job, outputs = box
    outputs = dict(outputs)
    outputs["sam_segmentation_full"] = base64.b64encode(_masks_npz(job.masks)).decode()
    outputs["sam_segmentation_full_filename"] = "segmentation_masks_full_x.npz"
    cand = _candidate(outputs, "sam_segmentation_full")
    assert cand.masks.shape[1:] == job.masks.shape[1:] != INFERENCE_RES
    _check_recovers(job, FlowGenerator(video=None).extract(cand, _request(job)), min_kept=120)


def _masks_npz(masks):
    import io

    buf = io.BytesIO()
    np.savez(buf, masks=masks.astype(np.uint8))
    return buf.getvalue()


def _save(folder, outputs):
    folder.mkdir(parents=True)
    for key, (name, data) in output_files(outputs, "job").items():
        (folder / name).write_bytes(data)


def test_a_megasam_depth_file_calibrates_when_the_tracker_file_has_no_depths(box, tmp_path):
    job, outputs = box
    _save(tmp_path / "art" / "seed42", outputs)
    folder = tmp_path / "art" / "seed42"
    tracker = next(folder.glob("tapip3d_output_*.npz"))
    with np.load(tracker) as data:
        kept = {k: data[k] for k in data.files if k != "depths"}
    np.savez(tracker, **kept)
    # MegaSaM at its own resolution (384 x 512), same camera, same scale error
    import cv2

    k = job.observation.intrinsics.copy()
    k[0] *= 512 / 320
    k[1] *= 384 / 240
    depth = cv2.resize(job.depth[0] * 1.3, (512, 384), interpolation=cv2.INTER_NEAREST)
    np.savez(folder / "scene_sgd_cvd_hr.npz", depths=np.repeat(depth[None], 2, 0).astype(np.float16),
             intrinsic=k, cam_c2w=np.repeat(np.eye(4)[None], 2, 0))
    (cand,) = ArtifactVideoSource(tmp_path / "art", job.observation, fps=8.0).candidates()
    assert cand.tracker.first_depth is None and cand.depth.depth.shape == (384, 512)
    result = FlowGenerator(video=None).extract(cand, _request(job))
    assert result.calibration.scale == pytest.approx(1 / 1.3, rel=2e-3)
    _check_recovers(job, result, atol=2e-3)  # float16 depth


def test_artifact_folders_are_checked_and_a_foreign_start_frame_rejects_its_candidate(box, tmp_path):
    import cv2

    job, outputs = box
    root = tmp_path / "art"
    with pytest.raises(FlowFormatError, match="art: not a folder"):
        artifact_folders(root)
    (root / "empty").mkdir(parents=True)
    with pytest.raises(FlowFormatError, match=r"empty: no tracker result \(tapip3d_output_\*.npz"):
        artifact_folders(root)
    (root / "empty").rmdir()
    _save(root / "a", outputs)
    _save(root / "b", outputs)
    (root / "b" / f"segmentation_masks_{JOB}.npz").unlink()
    with pytest.raises(FlowFormatError, match=r"b: no SAM masks"):
        artifact_folders(root)
    _save(root / "c", outputs)
    (root / "b" / "segmentation_masks_x.npz").write_bytes((root / "c" / f"segmentation_masks_{JOB}.npz").read_bytes())
    cv2.imwrite(str(root / "a" / "start.png"), job.rgb[0][..., ::-1])          # this run's frame
    cv2.imwrite(str(root / "c" / "start.png"), 255 - job.rgb[0][..., ::-1])    # another scene
    got = {c.label: c for c in ArtifactVideoSource(root, job.observation, fps=8.0).candidates()}
    assert got["a"].error is None and got["b"].error is None
    assert "start.png: differs from this run's first frame by" in got["c"].error


def test_a_malformed_tracker_file_names_the_file_and_the_key(box, tmp_path):
    job, outputs = box
    _save(tmp_path / "art" / "x", outputs)
    tracker = next((tmp_path / "art" / "x").glob("tapip3d_output_*.npz"))
    with np.load(tracker) as data:
        arrays = dict(data)
    arrays["extrinsics"] = arrays["extrinsics"][:, :3]
    np.savez(tracker, **arrays)
    (cand,) = ArtifactVideoSource(tmp_path / "art", job.observation, fps=8.0).candidates()
    assert cand.tracker is None and tracker.name in cand.error
    assert "extrinsics has shape (15, 3, 4), expected (T, 4, 4)" in cand.error
    result = FlowGenerator(video=None).extract(cand, _request(job))
    assert result.flow is None and result.error == cand.error
