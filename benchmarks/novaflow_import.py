"""NovaFlow server outputs -> ObjectFlow: accuracy and seconds per candidate (CPU, no renderer).

A box with known motion (``tests/novaflow_scene.py``) is written as the server writes a
``full`` job (``tests/novaflow_fake.py``: TAPIP3D npz at 543 x 724, SAM masks, mp4s), with a
depth model ``--scales`` times too far in its own world frame. Each job then goes through a
local server speaking the protocol (ZeroMQ on 127.0.0.1) into ``NovaFlowVideoSource`` and the
generator. Measured per job: payload size, seconds from submission to the decoded candidate
(transfer, restricted unpickling, base64, npz reading), seconds to calibrate, place and ground
it, and the flow's error against the true motion.

    python benchmarks/novaflow_import.py --json out.json [--frames 41] [--scales 0.7 1.3]
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
sys.path.insert(0, str(HERE.parent / "tests"))


def run_case(frames: int, scale: float, seed: int) -> dict:
    from novaflow_fake import FakeJob, FakeNovaFlowServer, server_outputs, tracker_camera
    from novaflow_scene import box_job, table_depth
    from physflow.flow.generator import FlowGenerator, FlowRequest
    from physflow.flow.novaflow_source import NovaFlowVideoSource

    job = box_job(frames=frames, seed=seed)
    obs = job.observation
    outputs = server_outputs(f"20260101_000000_{seed:08x}", job.rgb, job.depth, job.tracks, job.masks,
                             obs.intrinsics, obs.world_to_camera, fps=job.fps, depth_scale=scale,
                             tracker_world=tracker_camera(seed))
    payload = sum(len(v) for k, v in outputs.items() if not k.endswith("_filename"))
    request = FlowRequest(object_name="box", object_kind="rigid", instruction="move the box",
                          reference_depth=table_depth(), observation=obs)
    with FakeNovaFlowServer(lambda req: FakeJob(outputs=outputs), running_polls=0) as server:
        source = NovaFlowVideoSource("127.0.0.1", server.port, obs, prompt="move the box", object_prompt="box",
                                     seeds=[seed], fps=job.fps, poll_interval=0.01)
        start = time.perf_counter()
        (cand,) = list(source.candidates())
        receive = time.perf_counter() - start
    gen = FlowGenerator(video=None)
    start = time.perf_counter()
    result = gen.extract(cand, request)
    convert = time.perf_counter() - start
    kept = result.grounding.kept_index
    err = np.linalg.norm(result.flow.points - job.tracks.points[:, kept], axis=2)[result.flow.visible]
    return {"frames": frames, "depth_scale": scale, "tracks_in": int(job.tracks.track_count),
            "tracks_kept": int(len(kept)), "payload_mb": payload / 1e6,
            "calibration_error": abs(result.calibration.scale * scale - 1.0),
            "flow_error_median_mm": float(np.median(err) * 1e3), "flow_error_max_mm": float(err.max() * 1e3),
            "receive_seconds": receive, "convert_seconds": convert,
            "convert_seconds_by_stage": {k: round(v, 4) for k, v in gen.seconds.items()}}


def main(argv=None) -> None:
    import zmq

    from machine import cpu_name

    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--json", type=Path, required=True, help="where to write the results")
    parser.add_argument("--frames", type=int, default=41, help="frames per video (NovaFlow: 41)")
    parser.add_argument("--scales", type=float, nargs="+", default=[0.7, 1.3], help="depth models' scale errors")
    args = parser.parse_args(argv)
    rows = []
    for i, scale in enumerate(args.scales):
        rows.append(run_case(args.frames, scale, seed=i))
        print(json.dumps(rows[-1]), flush=True)
    out = {"machine": cpu_name(), "load_average_1min": os.getloadavg()[0], "pyzmq": zmq.__version__,
           "resolution_tracker": "724x543", "resolution_observation": "320x240", "results": rows}
    tmp = args.json.with_suffix(".tmp")
    tmp.write_text(json.dumps(out, indent=2))
    tmp.replace(args.json)


if __name__ == "__main__":
    main()
