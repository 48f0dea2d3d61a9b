"""How well the object's motion fitted to a flow ends where the object truly ends (CPU).

Per seed: the runner's flow generator (the config's video, depth, calibration, LK tracking and
grounding) makes the first natural candidate of a task config (as ``physflow run`` makes it); its Kabsch poses are fitted with
``poses_from_flow`` under each setting and compared with the rendered object poses at the last
frame: the xy error of the object's origin (the block's base centre) and the rotation error.

    python benchmarks/rigid_pose_fit.py --json out.json [--config tasks/configs/insert_block_panda.yaml] [--seeds 10]
"""

from __future__ import annotations

import argparse
import json
import platform
from pathlib import Path

import numpy as np

SETTINGS = {  # name: (noise_factor, hold_rotation_below)
    "plain": (None, 0.0),
    "noise_factor 2.5": (2.5, 0.0),
    "hold_rotation_below 0.6": (None, 0.6),
    "both": (2.5, 0.6),
}


def first_flow(cfg, seed: int):
    """(ObjectFlow, true object poses (T,4,4)) of the config's first natural candidate."""
    from physflow.flow.task_video import task_request
    from physflow.run.rope import video_source
    from physflow.run.runner import flow_generator, make_env
    from physflow.tasks.camera import read_camera

    cfg = cfg.with_overrides(seed=seed)
    env = make_env(cfg)
    try:
        env.reset(seed=seed)
        frame = read_camera(env, env.unwrapped.task_spec().camera_name)
        src = video_source(env, cfg)
        gen = flow_generator(cfg, src)
        cand = next(iter(src.candidates()))
        return gen.extract(cand, task_request(env, frame)).flow, cand.video.object_poses
    finally:
        env.close()


def end_errors(flow, true_poses) -> dict:
    """{setting: (xy error [m], rotation error [deg])} at the flow's last frame."""
    from scipy.spatial.transform import Rotation

    from physflow.plan.rigid.kabsch import poses_from_flow

    vis = flow.visible
    pts = np.where(vis[..., None], np.nan_to_num(flow.points), 0.0)
    counts = vis.sum(axis=1)
    few = max(6, int(0.1 * np.median(counts[counts > 0])))  # as RigidExecutor.plan
    truth = true_poses[-1] @ np.linalg.inv(true_poses[0])
    origin = true_poses[0][:3, 3]
    out = {}
    for name, (nf, hold) in SETTINGS.items():
        fit = poses_from_flow(pts, vis, bridge=True, chain=True, min_points=few, noise_factor=nf,
                              hold_rotation_below=hold).poses[-1]
        xy = np.linalg.norm((fit[:3, :3] @ origin + fit[:3, 3] - truth[:3, :3] @ origin - truth[:3, 3])[:2])
        rot = np.degrees(Rotation.from_matrix(fit[:3, :3].T @ truth[:3, :3]).magnitude())
        out[name] = (float(xy), float(rot))
    return out


def main() -> None:
    from machine import cpu_name

    from physflow.run.config import load_config

    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--json", type=Path, required=True)
    ap.add_argument("--config", default="tasks/configs/insert_block_panda.yaml")
    ap.add_argument("--seeds", type=int, default=10)
    args = ap.parse_args()
    cfg = load_config(args.config)
    per_seed = []
    for seed in range(args.seeds):
        per_seed.append(end_errors(*first_flow(cfg, seed)))
        print(seed, {k: f"{1000 * v[0]:.1f} mm / {v[1]:.2f} deg" for k, v in per_seed[-1].items()}, flush=True)
    summary = {}
    for name in SETTINGS:
        xy = np.array([s[name][0] for s in per_seed]) * 1000
        rot = np.array([s[name][1] for s in per_seed])
        summary[name] = dict(xy_mm_median=float(np.median(xy)), xy_mm_max=float(xy.max()),
                             rot_deg_median=float(np.median(rot)), rot_deg_max=float(rot.max()),
                             xy_mm=xy.round(2).tolist())
    record = dict(benchmark="rigid_pose_fit", config=args.config, seeds=args.seeds, machine=cpu_name(),
                  python=platform.python_version(), summary=summary)
    args.json.parent.mkdir(parents=True, exist_ok=True)
    args.json.write_text(json.dumps(record, indent=2))
    for name, s in summary.items():
        print(f"{name:24s} xy median {s['xy_mm_median']:.1f} mm, max {s['xy_mm_max']:.1f} mm; "
              f"rotation median {s['rot_deg_median']:.2f} deg, max {s['rot_deg_max']:.2f} deg")


if __name__ == "__main__":
    main()
