"""Where the flow's object ends, plain LK tracking vs mask-guided (``flow.track_mask_motion``), CPU.

Per seed: every natural candidate video of a task config is rendered once and run through the
runner's flow generator twice, the config's tracker with ``mask_motion`` off and on (all else
as configured). The object's motion is fitted to each flow as the rigid executor fits it, and
the object's first-frame points moved by it are compared with the rendered true motion at the
last frame (mean distance). Also: tracks visible on the last frame and tracking seconds.

    python benchmarks/flow_tracking.py --json out.json [--config tasks/configs/hang_mug_panda.yaml] [--seeds 10]
"""

from __future__ import annotations

import argparse
import json
import platform
from pathlib import Path

import numpy as np


def end_error(flow, true_poses) -> float:
    """Mean distance [m] at the last frame between the first-frame points moved by the fitted
    and by the true motion."""
    from physflow.plan.rigid.kabsch import poses_from_flow

    vis = flow.visible
    pts = np.where(vis[..., None], np.nan_to_num(flow.points), 0.0)
    counts = vis.sum(axis=1)
    few = max(6, int(0.1 * np.median(counts[counts > 0])))  # as RigidExecutor.plan
    fit = poses_from_flow(pts, vis, bridge=True, chain=True, min_points=few).poses[-1]
    truth = true_poses[-1] @ np.linalg.inv(true_poses[0])
    cloud = pts[0][vis[0]]
    a = cloud @ fit[:3, :3].T + fit[:3, 3]
    b = cloud @ truth[:3, :3].T + truth[:3, 3]
    return float(np.linalg.norm(a - b, axis=1).mean())


def seed_results(cfg, seed: int) -> dict:
    """{setting: [(end error [m], tracks on the last frame, tracking s) per natural candidate]}."""
    from physflow.flow.task_video import task_request
    from physflow.run.rope import video_source
    from physflow.run.runner import flow_generator, make_env
    from physflow.tasks.camera import read_camera

    cfg = cfg.with_overrides(seed=seed)
    env = make_env(cfg)
    try:
        env.reset(seed=seed)
        request = task_request(env, read_camera(env, env.unwrapped.task_spec().camera_name))
        src = video_source(env, cfg)
        videos = [c for c in src.candidates() if c.plausible]
    finally:
        env.close()
    out = {}
    for name, on in (("plain", False), ("mask_motion", True)):
        variant = cfg.model_copy(update={"flow": cfg.flow.model_copy(update={"track_mask_motion": on})})
        gen = flow_generator(variant, src)
        rows = []
        for cand in videos:
            gen.seconds.clear()
            result = gen.extract(cand, request)
            if result.flow is None:
                rows.append((float("nan"), 0, gen.seconds["track"]))
                continue
            rows.append((end_error(result.flow, cand.video.object_poses), int(result.flow.visible[-1].sum()),
                         gen.seconds["track"]))
        out[name] = rows
    return out


def main() -> None:
    from machine import cpu_name

    from physflow.run.config import load_config

    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--json", type=Path, required=True)
    ap.add_argument("--config", default="tasks/configs/hang_mug_panda.yaml")
    ap.add_argument("--seeds", type=int, default=10)
    args = ap.parse_args()
    cfg = load_config(args.config)
    per_seed = []
    for seed in range(args.seeds):
        per_seed.append(seed_results(cfg, seed))
        print(seed, {k: [f"{1000 * e:.1f} mm / {n} tracks" for e, n, _ in v] for k, v in per_seed[-1].items()},
              flush=True)
    summary = {}
    for name in ("plain", "mask_motion"):
        err = np.array([e for s in per_seed for e, _, _ in s[name]]) * 1000
        last = np.array([n for s in per_seed for _, n, _ in s[name]])
        secs = np.array([t for s in per_seed for _, _, t in s[name]])
        summary[name] = dict(end_error_mm_median=float(np.nanmedian(err)), end_error_mm_max=float(np.nanmax(err)),
                             over_20mm=int((err > 20).sum()), candidates=int(len(err)),
                             last_frame_tracks_median=float(np.median(last)), track_s_mean=float(secs.mean()),
                             end_error_mm=err.round(1).tolist())
    record = dict(benchmark="flow_tracking", config=args.config, seeds=args.seeds, machine=cpu_name(),
                  python=platform.python_version(), summary=summary)
    args.json.parent.mkdir(parents=True, exist_ok=True)
    tmp = args.json.with_suffix(".json.partial")
    tmp.write_text(json.dumps(record, indent=2))
    tmp.replace(args.json)
    for name, s in summary.items():
        print(f"{name:12s} end error median {s['end_error_mm_median']:.1f} mm, max {s['end_error_mm_max']:.1f} mm, "
              f"> 20 mm on {s['over_20mm']}/{s['candidates']}; last-frame tracks {s['last_frame_tracks_median']:.0f}; "
              f"tracking {s['track_s_mean']:.1f} s per candidate")


if __name__ == "__main__":
    main()
