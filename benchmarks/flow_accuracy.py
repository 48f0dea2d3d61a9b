"""Flow generator accuracy and runtime on the six task scenes (CPU, lavapipe rendering).

Per task and seed: the embedded video source renders natural and implausible candidates in the
task's ManiSkill scene; each goes through depth (global scale error 0.8 or 1.2 + noise),
calibration, LK tracking and grounding; the geometric selector picks one. Measured:
flow error of the first natural candidate against the true 3D motion of the tracked surface
points (rigid/drawer: the rendered object poses; rope: the simulated particles), calibration
error |scale x scale_error - 1|, whether selection picked a plausible candidate, and seconds
per stage. One flow image per task (seed 0, the selected candidate) goes to --images.

    python benchmarks/flow_accuracy.py --json out.json [--seeds 2] [--natural 2] [--tasks ...]
"""

from __future__ import annotations

import argparse
import json
import re
import time
from collections import defaultdict
from pathlib import Path

import numpy as np


def task_slug(task_id: str) -> str:
    """"PhysflowOpenDrawer-v1" -> "open_drawer"."""
    name = task_id.removeprefix("Physflow").split("-")[0]
    return re.sub(r"(?<!^)(?=[A-Z])", "_", name).lower()


def run_task(task_id: str, seeds: int, natural: int, frames: int, images: Path | None) -> dict:
    import gymnasium as gym

    import physflow.tasks.envs  # noqa: F401  (registers the envs)
    from physflow.flow.candidates import IMPLAUSIBLE_KINDS
    from physflow.flow.depth import NoisyRenderedDepth
    from physflow.flow.generator import FlowGenerator
    from physflow.flow.images import draw_flow_image, write_png_atomic
    from physflow.flow.select import GeometricSelector
    from physflow.flow.task_video import ImaginedTaskVideoSource, task_request
    from flow_truth import true_surface_motion

    start = time.perf_counter()
    env = gym.make(task_id, robot_uids="panda", obs_mode="rgb+depth+segmentation")
    seconds, errors, calib, picks, counts, failures = defaultdict(float), [], [], [], [], []
    candidates_run = 0
    for seed in range(seeds):
        env.reset(seed=seed)
        request = task_request(env)
        scale_error = 1.2 if seed % 2 == 0 else 0.8
        source = ImaginedTaskVideoSource(env, frame_count=frames, count=natural,
                                         implausible=IMPLAUSIBLE_KINDS, seed=seed)
        gen = FlowGenerator(source, depth=NoisyRenderedDepth(scale_error=scale_error, noise=0.003, seed=seed))
        results, measured = [], False
        stream = iter(source.candidates())
        while True:
            with gen.timed("video"):
                cand = next(stream, None)
            if cand is None:
                break
            res = gen.extract(cand, request)
            results.append(res)
            candidates_run += 1
            if res.calibration is not None:
                calib.append(abs(res.calibration.scale * scale_error - 1.0))
            if cand.plausible and not measured and res.flow is not None:
                mask0 = cand.video.object_mask(request.object_name)[0]
                idx = res.grounding.kept_index
                truth = true_surface_motion(cand.video, res.tracks.pixels[0, idx], mask0)
                err = np.linalg.norm(res.flow.points - truth, axis=2)[res.flow.visible]
                errors.append(err)
                counts.append(res.flow.point_count)
                measured = True
        usable = [r for r in results if r.flow is not None]
        if not usable:  # e.g. the object leaves the camera's view: nothing can be tracked
            failures.append(f"seed {seed}: " + "; ".join(f"{r.label}: {r.error}" for r in results))
            picks.append(False)
            for k, v in gen.seconds.items():
                seconds[k] += v
            continue
        with gen.timed("select"):
            selector = GeometricSelector(request.table_height, request.target, object_points=request.object_points)
            best, scores = selector.select([r.flow for r in usable])
        picks.append(bool(usable[best].plausible))
        if images is not None and seed == 0:
            r = usable[best]
            write_png_atomic(images / f"flow_{task_slug(task_id)}.png",
                             draw_flow_image(r.first_frame, r.flow, r.intrinsics, r.world_to_camera,
                                             label=f"{request.instruction} (#{results.index(r)})"))
        for k, v in gen.seconds.items():
            seconds[k] += v
    env.close()
    err = np.concatenate(errors) if errors else np.array([np.nan])
    return {
        "task": task_id,
        "seeds": seeds,
        "candidates": candidates_run,
        "flow_error_median_mm": float(np.median(err) * 1e3),
        "flow_error_p90_mm": float(np.percentile(err, 90) * 1e3),
        "flow_points_mean": float(np.mean(counts)) if counts else 0.0,
        "calibration_error_max": float(max(calib)) if calib else float("nan"),
        "selection_accuracy": float(np.mean(picks)),
        "seconds_per_candidate": {k: v / max(candidates_run, 1) for k, v in sorted(seconds.items())},
        "wall_seconds": time.perf_counter() - start,
        "failures": failures,
    }


def main(argv=None) -> None:
    from physflow.tasks import TASK_IDS

    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--json", type=Path, required=True, help="where to write the results")
    parser.add_argument("--tasks", nargs="*", default=list(TASK_IDS))
    parser.add_argument("--seeds", type=int, default=2)
    parser.add_argument("--natural", type=int, default=2, help="natural candidates per seed")
    parser.add_argument("--frames", type=int, default=41)
    parser.add_argument("--images", type=Path, default=Path("docs/images"), help="flow image folder ('' = none)")
    args = parser.parse_args(argv)
    images = args.images if str(args.images) else None
    if images is not None:
        images.mkdir(parents=True, exist_ok=True)
    rows = []
    for task in args.tasks:
        row = run_task(task, args.seeds, args.natural, args.frames, images)
        rows.append(row)
        print(json.dumps(row), flush=True)
    out = {"device": "cpu", "frames": args.frames, "resolution": "640x480", "results": rows}
    tmp = args.json.with_suffix(".tmp")
    tmp.write_text(json.dumps(out, indent=2))
    tmp.replace(args.json)


if __name__ == "__main__":
    main()
