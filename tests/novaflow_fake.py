"""A stand-in for NovaFlow's generator server: its protocol and its exact output formats.

``server_outputs`` writes what ``server/ray_pipeline_server.py`` returns for a ``full`` job, from
tracks whose true motion is known (physflow's own embedded generator, or a synthetic scene):
the TAPIP3D npz at the server's inference resolution (543 x 724, intrinsics scaled per axis by
(res - 1) / (orig - 1)), with a depth model's scale error and its own world frame, SAM's masks on
the same frames, and the mp4 files. ``FakeNovaFlowServer`` answers ``pipeline`` / ``status`` /
``system_status`` on a ZeroMQ REP socket bound to 127.0.0.1 from a thread that stops by itself.
"""

from __future__ import annotations

import base64
import io
import os
import pickle
import threading
import time
import uuid
from dataclasses import dataclass
from datetime import datetime

import numpy as np

INFERENCE_RES = (543, 724)  # the server's TAPIP3D frames (H, W)


def _b64(data: bytes) -> str:
    return base64.b64encode(data).decode("utf-8")


def _npz_bytes(**arrays) -> bytes:
    buf = io.BytesIO()
    np.savez(buf, **arrays)  # the server writes with np.savez
    return buf.getvalue()


def _mp4_bytes(frames: np.ndarray, fps: float) -> bytes:
    import imageio.v3 as iio

    h, w = (frames.shape[1] // 2) * 2, (frames.shape[2] // 2) * 2  # H.264 wants even sizes
    return iio.imwrite("<bytes>", frames[:, :h, :w], extension=".mp4", fps=fps, macro_block_size=1)


def tracker_camera(seed: int = 0) -> np.ndarray:
    """(4, 4) world-to-camera of a depth model's own world frame (a rotation and a shift)."""
    rng = np.random.default_rng(seed)
    q = rng.normal(size=4)
    q /= np.linalg.norm(q)
    w, x, y, z = q
    out = np.eye(4)
    out[:3, :3] = [[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                   [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                   [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]]
    out[:3, 3] = rng.uniform(-0.5, 0.5, 3)
    return out


def server_intrinsics(k_obs: np.ndarray, obs_size, video_size, res) -> np.ndarray:
    """The server's chain: the config's K scaled to the generated video (ratio), then to the
    tracker's frames ((res - 1) / (orig - 1), per axis)."""
    k = np.array(k_obs, dtype=np.float64)
    (oh, ow), (vh, vw), (rh, rw) = obs_size, video_size, res
    k[0, :] *= vw / ow
    k[1, :] *= vh / oh
    k[0, :] *= (rw - 1) / (vw - 1)
    k[1, :] *= (rh - 1) / (vh - 1)
    return k


def server_outputs(job_id: str, rgb: np.ndarray, depth: np.ndarray, tracks, masks: np.ndarray,
                   intrinsics: np.ndarray, world_to_camera: np.ndarray, *, fps: float, depth_scale: float = 1.3,
                   tracker_world: np.ndarray | None = None, res=INFERENCE_RES) -> dict:
    """The ``outputs`` dict of a completed ``full`` job.

    rgb (T,H,W,3) uint8, depth (T,H,W) [m] true, masks (T,H,W) bool: the generated video at the
    observation's resolution; tracks: its world-frame ``Tracks3D`` (the motion to recover);
    intrinsics / world_to_camera: the real camera. The depth model is ``depth_scale`` too far and
    reconstructs in the frame ``tracker_world`` (world-to-camera, default :func:`tracker_camera`).
    """
    import cv2

    t, h, w = rgb.shape[:3]
    rh, rw = res
    e_tracker = tracker_camera() if tracker_world is None else tracker_world
    k = server_intrinsics(intrinsics, (h, w), (h, w), res)
    video = np.stack([cv2.resize(f, (rw, rh), interpolation=cv2.INTER_LINEAR) for f in rgb])
    depths = np.stack([cv2.resize(d * depth_scale, (rw, rh), interpolation=cv2.INTER_LINEAR) for d in depth])
    seg = np.stack([cv2.resize(m.astype(np.uint8), (rw, rh), interpolation=cv2.INTER_NEAREST) for m in masks])
    points = np.array(tracks.points, dtype=np.float64)
    for i in range(1, t):  # TAPIP3D predicts every point in every frame: hold the last position
        lost = ~np.isfinite(points[i]).all(axis=1)
        points[i, lost] = points[i - 1, lost]
    cam = points @ world_to_camera[:3, :3].T + world_to_camera[:3, 3]
    inv = np.linalg.inv(e_tracker)
    coords = (depth_scale * cam) @ inv[:3, :3].T + inv[:3, 3]
    first = tracks.visible.argmax(axis=0)
    queries = np.concatenate([first[:, None], coords[first, np.arange(coords.shape[1])]], axis=1)
    tapip3d = _npz_bytes(
        video=(video.transpose(0, 3, 1, 2) / 255.0).astype(np.float32), depths=depths.astype(np.float32),
        intrinsics=np.repeat(k[None], t, axis=0).astype(np.float32),
        extrinsics=np.repeat(e_tracker[None], t, axis=0).astype(np.float32),
        coords=coords.astype(np.float32), visibs=tracks.visible.copy(), query_points=queries.astype(np.float32))
    overlay = video.copy()
    overlay[seg > 0] = (0.5 * overlay[seg > 0] + [0, 127, 0]).astype(np.uint8)
    return {
        "wan_video": _b64(_mp4_bytes(rgb, fps)), "wan_video_filename": f"wan_output_{job_id}.mp4",
        "tapip3d_results": _b64(tapip3d), "tapip3d_results_filename": f"tapip3d_output_{job_id}.npz",
        "sam_segmentation": _b64(_npz_bytes(masks=seg)),
        "sam_segmentation_filename": f"segmentation_masks_{job_id}.npz",
        "sam_segmentation_video": _b64(_mp4_bytes(overlay, fps)),
        "sam_segmentation_video_filename": f"segmentation_video_{job_id}.mp4",
    }


class _CallsSystem:
    """A pickle that would run a shell command when loaded by ``pickle.loads``."""

    def __init__(self, command: str) -> None:
        self.command = command

    def __reduce__(self):
        return os.system, (self.command,)


def malicious_reply(command: str) -> bytes:
    """A status reply whose unpickling calls ``os.system(command)``."""
    return pickle.dumps({"job_id": "x", "status": "completed", "result": _CallsSystem(command)})


@dataclass
class FakeJob:
    """What the fake server does with a job: complete with ``outputs``, fail with ``fail``,
    complete with an error result (``error_result``), never finish (``hang``), or answer its
    status with the raw bytes ``raw_reply``."""

    outputs: dict | None = None
    fail: str | None = None
    error_result: str | None = None
    hang: bool = False
    raw_reply: bytes | None = None


class FakeNovaFlowServer:
    """The server's ZeroMQ REP loop in a thread on 127.0.0.1 (a free port), for ``lifetime`` s.

    answer(request) -> FakeJob decides each submitted job; a job reports ``pending``, then
    ``running`` for ``running_polls`` status requests, then its end. ``requests`` records every
    request received. Use as a context manager (the thread stops on exit, or by itself).
    """

    def __init__(self, answer, *, running_polls: int = 1, lifetime: float = 300.0, refuse: str | None = None):
        import zmq

        self.answer, self.running_polls, self.refuse = answer, int(running_polls), refuse
        self.requests: list[dict] = []
        self.jobs: dict[str, dict] = {}
        self._context = zmq.Context()
        self._socket = self._context.socket(zmq.REP)
        self._socket.setsockopt(zmq.LINGER, 0)
        self._socket.bind("tcp://127.0.0.1:*")
        self.port = int(self._socket.getsockopt_string(zmq.LAST_ENDPOINT).rsplit(":", 1)[1])
        self._deadline = time.monotonic() + lifetime
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._serve, daemon=True)

    def __enter__(self) -> "FakeNovaFlowServer":
        self._thread.start()
        return self

    def __exit__(self, *exc) -> None:
        self._stop.set()
        self._thread.join(timeout=5)
        self._socket.close(linger=0)
        self._context.term()

    def _serve(self) -> None:
        while not self._stop.is_set() and time.monotonic() < self._deadline:
            if not self._socket.poll(50):
                continue
            request = pickle.loads(self._socket.recv())  # the server trusts its clients; so does this one
            self.requests.append(request)
            reply = self._reply(request)
            self._socket.send(reply if isinstance(reply, bytes) else pickle.dumps(reply))

    def _reply(self, request: dict):
        kind = request.get("type", "pipeline")
        if kind == "pipeline":
            if self.refuse is not None:
                return {"status": "error", "error": self.refuse}
            job_id = f"{datetime.now():%Y%m%d_%H%M%S}_{uuid.uuid4().hex[:8]}"
            self.jobs[job_id] = {"spec": self.answer(request), "polls": 0, "created": datetime.now().isoformat()}
            return {"status": "queued", "job_id": job_id, "message": f"Job {job_id} queued for full pipeline processing"}
        if kind == "status":
            job = self.jobs.get(request.get("job_id"))
            if job is None:
                return {"status": "error", "error": f"Job {request.get('job_id')} not found"}
            return self._status(request["job_id"], job)
        if kind == "system_status":
            return {"status": "success", "total_jobs": len(self.jobs), "queue_size": 0}
        return {"status": "error", "error": f"Unknown request type: {kind}"}

    def _status(self, job_id: str, job: dict):
        spec: FakeJob = job["spec"]
        job["polls"] += 1
        record = {"job_id": job_id, "created_at": job["created"], "gpu_id": 0}
        if job["polls"] == 1:
            return dict(record, status="pending")
        if spec.hang or job["polls"] <= 1 + self.running_polls:
            return dict(record, status="running", started_at=job["created"])
        if spec.raw_reply is not None:
            return spec.raw_reply
        if spec.fail is not None:
            return dict(record, status="failed", error=spec.fail)
        done = dict(record, status="completed", started_at=job["created"], completed_at=datetime.now().isoformat())
        if spec.error_result is not None:
            return dict(done, result={"status": "error", "mode": "full", "error": spec.error_result})
        return dict(done, result={"status": "success", "mode": "full", "outputs": spec.outputs,
                                  "processing_time": 1.0, "timings": {"wan_video_generation": 1.0}})
