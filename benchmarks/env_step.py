"""Time the physflow task envs on this machine: ms per env step and per rendered frame.

For each task x robot: one env (``sim_backend="physx_cpu"``, ``obs_mode="state"``,
``control_mode="pd_joint_pos"`` holding the start pose); ``step_ms`` is the mean wall time of
``env.step`` (PhysX at 100 Hz, 5 substeps per 20 Hz control step; for the rope also 1000
spring-mass substeps), ``sensor_frame_ms`` the time to render and read the 640x480
RGB + depth + segmentation ``base_camera`` (``read_camera(env)``), ``human_frame_ms`` the
512x512 ``render_camera``. Usage: ``python benchmarks/env_step.py --json out.json [--steps 30]
[--images docs/images]`` (the last saves each env's first human-camera frame as
``task_<name>_<robot>.png``).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time

import numpy as np


def _hold_action(env) -> np.ndarray:
    u = env.unwrapped
    q = u.agent.robot.get_qpos()[0].numpy()
    return q if u.robot_uids == "spot_arm" else np.r_[q[:7], q[7]]


def image_name(task_id: str, robot: str) -> str:
    """``PhysflowHangMug-v1`` + ``panda`` -> ``task_hang_mug_panda.png``."""
    import re

    stem = re.sub(r"(?<!^)(?=[A-Z])", "_", task_id.removeprefix("Physflow").split("-")[0]).lower()
    return f"task_{stem}_{robot}.png"


def time_env(task_id: str, robot: str, steps: int, frames: int, image_dir: str | None = None) -> dict:
    import gymnasium as gym

    from physflow.tasks.camera import read_camera

    t0 = time.perf_counter()
    env = gym.make(task_id, robot_uids=robot, obs_mode="state", control_mode="pd_joint_pos", render_mode="rgb_array")
    env.reset(seed=0)
    make_s = time.perf_counter() - t0
    if image_dir:
        import imageio

        imageio.imwrite(os.path.join(image_dir, image_name(task_id, robot)), np.asarray(env.render()[0]))
    act = _hold_action(env)
    env.step(act)  # warm-up
    t0 = time.perf_counter()
    for _ in range(steps):
        env.step(act)
    step_ms = (time.perf_counter() - t0) / steps * 1e3
    read_camera(env)
    t0 = time.perf_counter()
    for _ in range(frames):
        frame = read_camera(env)
    sensor_ms = (time.perf_counter() - t0) / frames * 1e3
    env.render()
    t0 = time.perf_counter()
    for _ in range(frames):
        env.render()
    human_ms = (time.perf_counter() - t0) / frames * 1e3
    env.close()
    return dict(task=task_id, robot=robot, make_s=round(make_s, 2), step_ms=round(step_ms, 2),
                sensor_frame_ms=round(sensor_ms, 2), human_frame_ms=round(human_ms, 2),
                sensor_resolution=[frame.width, frame.height])


def main(argv=None) -> None:
    from physflow.tasks import TASK_IDS

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--json", required=True, help="output JSON path")
    ap.add_argument("--steps", type=int, default=30, help="env steps timed per env")
    ap.add_argument("--frames", type=int, default=5, help="rendered frames timed per camera")
    ap.add_argument("--tasks", nargs="*", default=list(TASK_IDS))
    ap.add_argument("--robots", nargs="*", default=["panda", "spot_arm"])
    ap.add_argument("--images", default=None, help="folder for one human-camera PNG per env")
    args = ap.parse_args(argv)
    unknown = sorted(set(args.tasks) - set(TASK_IDS))
    if unknown:
        raise SystemExit(f"--tasks: unknown task ids {unknown}; known {list(TASK_IDS)}")
    if args.steps < 1 or args.frames < 1:
        raise SystemExit("--steps and --frames must be >= 1")
    if args.images:
        os.makedirs(args.images, exist_ok=True)
    rows = []
    for task_id in args.tasks:
        for robot in args.robots:
            rows.append(time_env(task_id, robot, args.steps, args.frames, args.images))
            print(json.dumps(rows[-1]))
    out = dict(machine=dict(cpu_count=os.cpu_count(), platform=platform.platform(), processor=platform.processor()),
               steps=args.steps, frames=args.frames, results=rows)
    tmp = f"{args.json}.{os.getpid()}.tmp"
    with open(tmp, "w") as f:
        json.dump(out, f, indent=2)
    os.replace(tmp, args.json)  # no partial file on failure


if __name__ == "__main__":
    main()
