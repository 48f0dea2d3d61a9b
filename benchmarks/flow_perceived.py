"""The selected flow's error against the true object motion: perceived stages vs the oracles.

Per task config and seed, the runner's flow stages run twice on the same episode: with every
oracle switch off that has a perceived replacement (robot in view, sensor depth, monocular video
depth + affine calibration, grounding on the point cloud, the goal relative to the perceived
target, the perceived selector) and with every oracle on. Measured on the selected candidate:
the error of the object's origin moved by the flow's fitted motion (Kabsch, as the executor
fits it) against where the imagined video truly moved it, at the middle and the last frame
(and its horizontal part at the last) [mm]; which candidate was selected; seconds. The truth is the imagined video's own object poses.

    python benchmarks/flow_perceived.py --json out.json --seeds 100 101 [--configs ...]
"""

from __future__ import annotations

import argparse
import json
import os
import time
from pathlib import Path

import numpy as np

PERCEIVED = {"grounding": False, "robot_hidden": False, "sensor_depth": False, "video_depth": False,
             "video_goal": False, "selector_goal": False, "obstacles": False, "table_height": False,
             "object_at_rest": False}


def origin_errors(flow, true_poses: np.ndarray) -> np.ndarray:
    """(T, 3) [m] offset of the object's origin moved by the flow's fitted motion from its truly
    moved position (true_poses (T, 4, 4) object-to-world)."""
    from physflow.plan.rigid.kabsch import poses_from_flow

    pts = np.where(flow.visible[..., None], np.nan_to_num(flow.points), 0.0)
    fitted = poses_from_flow(pts, flow.visible, bridge=True, chain=True, min_points=6).poses
    rel = true_poses @ np.linalg.inv(true_poses[0])
    o = true_poses[0][:3, 3]
    est = np.einsum("tij,j->ti", fitted[:, :3, :3], o) + fitted[:, :3, 3]
    tru = np.einsum("tij,j->ti", rel[:, :3, :3], o) + rel[:, :3, 3]
    return est - tru


def one_flow(env, cfg) -> dict:
    """Run the runner's flow stages for ``cfg`` on ``env`` (reset to cfg.seed); the selected
    candidate's errors."""
    from physflow.run.flow_request import flow_request
    from physflow.run.perception import Perception
    from physflow.run.rope_video import video_source
    from physflow.run.runner import flow_generator, flow_selector, reselect

    start = time.perf_counter()
    env.reset(seed=cfg.seed)
    perception = Perception(env, cfg)
    view = perception.observe()
    request = flow_request(view, perception)
    mask = None if perception.truths.switches["grounding"] else perception.object_mask(view)
    source = video_source(env, cfg, None, perception.truths, perception, view)
    poses = {m.label: m.object_poses for m in source.motions()}
    result = flow_generator(cfg, source, None, perception.truths, object_mask=mask).generate(request)
    if not perception.truths.switches["selector_goal"]:
        reselect(result, request, flow_selector(cfg))
    chosen = result.candidates[result.selected]
    offset = origin_errors(result.flow, poses[chosen.label])
    err = np.linalg.norm(offset, axis=1)
    return {"seed": cfg.seed, "selected": chosen.label, "privileged": perception.truths.used,
            "origin_error_mid_mm": float(err[len(err) // 2] * 1e3), "origin_error_end_mm": float(err[-1] * 1e3),
            "origin_error_end_xy_mm": float(np.linalg.norm(offset[-1, :2]) * 1e3),
            "tracks_end": int(result.flow.visible[-1].sum()), "tracks": int(result.flow.point_count),
            "seconds": time.perf_counter() - start}


def main(argv=None) -> None:
    from physflow.run.config import load_config
    from physflow.run.runner import make_env
    from machine import cpu_name

    root = Path(__file__).resolve().parents[1] / "tasks" / "configs"
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--json", type=Path, required=True)
    parser.add_argument("--configs", nargs="*", default=[str(root / f) for f in (
        "place_cup_panda.yaml", "insert_block_spot.yaml", "water_plant_panda.yaml")])
    parser.add_argument("--seeds", nargs="+", type=int, default=[100, 101])
    args = parser.parse_args(argv)
    rows = []
    for path in args.configs:
        base = load_config(path)
        env = make_env(base)
        try:
            for mode in ("perceived", "oracle"):
                oracle = PERCEIVED if mode == "perceived" else dict.fromkeys(PERCEIVED, True)
                data = base.model_dump()
                data["oracle"] = dict(data["oracle"], **oracle)
                data["flow"]["calibration"] = "affine" if mode == "perceived" else "median"
                for seed in args.seeds:
                    from physflow.run.config import validate_config

                    cfg = validate_config(dict(data, seed=seed), base.source_file)
                    row = dict(config=Path(path).name, mode=mode, **one_flow(env, cfg))
                    rows.append(row)
                    print(json.dumps(row), flush=True)
        finally:
            env.close()
    summary = {}
    for mode in ("perceived", "oracle"):
        end = [r["origin_error_end_mm"] for r in rows if r["mode"] == mode]
        summary[mode] = {"median_end_error_mm": float(np.median(end)) if end else None,
                         "max_end_error_mm": float(np.max(end)) if end else None}
    out = {"machine": cpu_name(), "load_average": os.getloadavg(), "seeds": args.seeds, "summary": summary,
           "results": rows}
    tmp = args.json.with_suffix(".tmp")
    tmp.write_text(json.dumps(out, indent=2) + "\n")
    tmp.replace(args.json)


if __name__ == "__main__":
    main()
