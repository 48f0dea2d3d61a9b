"""The selected flow's error against the true object motion: perceived stages vs the oracles.

Per task config and seed, the runner's flow stages run twice on the same episode: with every
oracle switch off that has a perceived replacement on that task and robot (``eval_ablation``'s
``perceived``: the robot in view and its look pose taken first, sensor depth, monocular video
depth with the runner's affine calibration, grounding on the point cloud, the goal relative to
the perceived target, the perceived selector) and with every oracle on. Measured on the
selected candidate: the error of the object's origin moved by the flow's motion as the config's
executor fits it (``RigidExecutor.object_motion``: Kabsch with its settings; a drawer: its
tracks' mean displacement) against where the imagined
video truly moved it, at the middle and the last frame (and its horizontal part at the last)
[mm]; which candidate was selected; seconds. The truth is the imagined video's own object poses.

    python benchmarks/flow_perceived.py --json out.json --seeds 100 101 [--configs ...]
        [--stages grounding video_depth ...]

The default configs are the rigid and articulated tasks with both robots; the summary gives the
median and the largest end error per mode, over all and per task. ``--stages`` adds the
per-stage ablation: one mode ``perceived+NAME`` per name, perceived with that one oracle on
(``robot_hidden`` turns ``video_robot_hidden`` on with it: the robot in view is one stage).
"""

from __future__ import annotations

import argparse
import json
import os
import time
from pathlib import Path

import numpy as np

from physflow.run.oracle import TRUTHS

CONFIGS = [f"{task}_{robot}.yaml" for task in ("place_cup", "insert_block", "water_plant", "hang_mug", "open_drawer")
           for robot in ("panda", "spot")]


def origin_errors(motion: np.ndarray, true_poses: np.ndarray) -> np.ndarray:
    """(T, 3) [m] offset of the object's origin moved by ``motion`` (T, 4, 4), the executor's
    fit of the flow (``RigidExecutor.object_motion``), from its truly moved position
    (``true_poses`` (T, 4, 4) object-to-world; a drawer: its handle's shifts)."""
    rel = true_poses @ np.linalg.inv(true_poses[0])
    o = true_poses[0][:3, 3]
    est = np.einsum("tij,j->ti", motion[:, :3, :3], o) + motion[:, :3, 3]
    tru = np.einsum("tij,j->ti", rel[:, :3, :3], o) + rel[:, :3, 3]
    return est - tru


def one_flow(env, cfg) -> dict:
    """Run the runner's flow stages for ``cfg`` on ``env`` (reset to cfg.seed); the selected
    candidate's errors."""
    from physflow.flow.task_video import drawer_handle_shifts
    from physflow.plan.types import PlanningError
    from physflow.run.flow_request import flow_request
    from physflow.run.look_pose import first_look
    from physflow.run.oracle import Truths
    from physflow.run.perception import Perception
    from physflow.run.rigid import rigid_executor
    from physflow.run.rope_video import video_source
    from physflow.run.runner import flow_generator

    start = time.perf_counter()
    env.reset(seed=cfg.seed)
    truths = Truths.from_config(cfg)
    first_look(env, cfg, truths)  # as the runner: the arm out of the camera's view first
    perception = Perception(env, cfg, truths)
    view = perception.observe()
    request = flow_request(view, perception)
    mask = None if perception.truths.switches["grounding"] else perception.object_mask(view)
    source = video_source(env, cfg, None, perception.truths, perception, view)
    poses = {m.label: m.object_poses if m.object_poses is not None
             else drawer_handle_shifts(env.unwrapped, m.joint_values) for m in source.motions()}
    result = flow_generator(cfg, source, None, perception.truths, object_mask=mask).generate(request)
    chosen = result.candidates[result.selected]
    row = {"seed": cfg.seed, "selected": chosen.label, "privileged": perception.truths.used,
           "tracks_end": int(result.flow.visible[-1].sum()), "tracks": int(result.flow.point_count)}
    try:
        motion = rigid_executor(cfg.robot, cfg).object_motion(result.flow, perception.object_kind)
    except PlanningError as err:  # no motion from the flow: the run would end with `tracking`
        return dict(row, failure=str(err), seconds=time.perf_counter() - start)
    offset = origin_errors(motion, poses[chosen.label])
    err = np.linalg.norm(offset, axis=1)
    return dict(row, origin_error_mid_mm=float(err[len(err) // 2] * 1e3), origin_error_end_mm=float(err[-1] * 1e3),
                origin_error_end_xy_mm=float(np.linalg.norm(offset[-1, :2]) * 1e3), seconds=time.perf_counter() - start)


def stage_section(cfg, mode: str) -> dict:
    """The ``oracle:`` section of ``mode``: ``perceived``, ``oracle`` or ``perceived+NAME``."""
    from eval_ablation import oracle_section

    base, _, name = mode.partition("+")
    section = oracle_section(cfg, base)
    if name:
        section[name] = True
        if name == "robot_hidden":  # the robot out of both views: one stage
            section["video_robot_hidden"] = True
    return section


def _stats(rows: list) -> dict:
    end = [r["origin_error_end_mm"] for r in rows if "origin_error_end_mm" in r]
    return {"median_end_error_mm": float(np.median(end)) if end else None,
            "max_end_error_mm": float(np.max(end)) if end else None, "flows": len(end),
            "no_motion": sum("failure" in r for r in rows)}


def main(argv=None) -> None:
    from physflow.run.config import load_config
    from physflow.run.runner import make_env
    from machine import cpu_name

    root = Path(__file__).resolve().parents[1] / "tasks" / "configs"
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--json", type=Path, required=True)
    parser.add_argument("--configs", nargs="*", default=[str(root / f) for f in CONFIGS])
    parser.add_argument("--seeds", nargs="+", type=int, default=[100, 101])
    parser.add_argument("--stages", nargs="*", default=[], choices=sorted(TRUTHS),
                        help="oracles turned on one at a time over the perceived stages")
    args = parser.parse_args(argv)
    modes = ["perceived", "oracle"] + [f"perceived+{name}" for name in args.stages]
    rows = []
    for path in args.configs:
        base = load_config(path)
        env = make_env(base)
        try:
            for mode in modes:
                data = base.model_dump(exclude_unset=True)  # only what the config gives: its key checks stay exact
                data["oracle"] = stage_section(base, mode)
                for seed in args.seeds:
                    from physflow.run.config import validate_config

                    cfg = validate_config(dict(data, seed=seed), base.source_file)
                    row = dict(config=Path(path).name, task=cfg.task, robot=cfg.robot, mode=mode, **one_flow(env, cfg))
                    rows.append(row)
                    print(json.dumps(row), flush=True)
        finally:
            env.close()
    summary = {}
    for mode in modes:
        summary[mode] = _stats([r for r in rows if r["mode"] == mode])
        summary[mode]["per_task"] = {task: _stats([r for r in rows if r["mode"] == mode and r["task"] == task])
                                     for task in sorted({r["task"] for r in rows})}
    out = {"machine": cpu_name(), "load_average": os.getloadavg(), "seeds": args.seeds, "summary": summary,
           "results": rows}
    tmp = args.json.with_suffix(".tmp")
    tmp.write_text(json.dumps(out, indent=2) + "\n")
    tmp.replace(args.json)


if __name__ == "__main__":
    main()
