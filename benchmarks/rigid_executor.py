"""Rigid executor benchmark: Kabsch accuracy vs outliers, trajopt solve times, task success.

    python benchmarks/rigid_executor.py --json out.json [--seeds 10] [--task-seeds 3]
        [--robots panda spot_arm] [--tasks PhysflowPlaceCup-v1 ...] [--skip-tasks | --only-tasks]

Sections of the JSON: ``kabsch`` (rotation [deg] / translation [mm] errors per outlier fraction,
RANSAC and plain), ``trajopt`` (solve time median / p90 [ms] for T = 50 per robot, with and
without collision terms), ``tasks`` (success per task and robot over seeds, with the flow of
each scene's reference motion).
"""

from __future__ import annotations

import argparse
import json
import platform
import time

import numpy as np
from scipy.spatial.transform import Rotation

TASKS = ("PhysflowHangMug-v1", "PhysflowInsertBlock-v1", "PhysflowPlaceCup-v1", "PhysflowOpenDrawer-v1")


def kabsch_section(seeds: int) -> dict:
    from physflow.plan.rigid.kabsch import poses_from_flow

    out = {}
    for frac in (0.0, 0.1, 0.3, 0.5):
        rows = {"ransac": [], "plain": []}
        for seed in range(seeds):
            rng = np.random.default_rng(seed)
            n_t, n_k = 12, 120
            base = rng.uniform(-0.05, 0.05, (n_k, 3)) + [0.5, 0, 0.1]
            centre = base.mean(axis=0)
            rots = Rotation.from_rotvec(np.linspace(0, 1, n_t)[:, None] * rng.normal(size=3) * 0.6).as_matrix()
            shift = np.linspace(0, 1, n_t)[:, None] * rng.uniform(-0.2, 0.2, 3)
            pts = np.einsum("tij,kj->tki", rots, base - centre) + centre + shift[:, None]
            pts += rng.normal(scale=0.001, size=pts.shape)
            bad = rng.random(n_k) < frac
            pts[:, bad] += np.cumsum(rng.normal(scale=0.02, size=(n_t, n_k, 3)), axis=0)[:, bad]
            vis = np.ones((n_t, n_k), bool)
            for name, robust in (("ransac", True), ("plain", False)):
                fp = poses_from_flow(pts, vis, robust=robust, threshold=0.01, seed=seed)
                r_err = max(np.degrees(Rotation.from_matrix(fp.poses[t, :3, :3].T @ rots[t]).magnitude())
                            for t in range(n_t))
                est = fp.poses[:, :3, :3] @ centre + fp.poses[:, :3, 3]
                t_err = float(np.max(np.linalg.norm(est - (centre + shift), axis=1))) * 1000
                rows[name].append((r_err, t_err))
        out[f"{frac:.1f}"] = {name: {"max_rotation_deg": float(np.max([r for r, _ in v])),
                                     "max_translation_mm": float(np.max([t for _, t in v]))}
                              for name, v in rows.items()}
    return out


def _trajopt_case(model, rng, horizon, dt):
    """A reachable start, a 10-20 cm straight end-effector line, a box beside it."""
    from physflow.plan.rigid.collision import Obstacles

    chain = model.chain
    for _ in range(100):
        q0 = np.clip(model.rest + rng.normal(scale=0.3, size=chain.dof), chain.lower, chain.upper)
        start = chain.fk(q0)
        if start[2, 3] > 0.15:
            break
    step = rng.normal(size=3)
    step *= rng.uniform(0.1, 0.2) / np.linalg.norm(step)
    targets = np.tile(start, (horizon, 1, 1))
    targets[:, :3, 3] += np.linspace(0, 1, horizon)[:, None] * step
    side = np.cross(step, [0, 0, 1.0])
    side /= max(np.linalg.norm(side), 1e-9)
    mid = start[:3, 3] + 0.5 * step + 0.15 * side
    obstacles = Obstacles().add_box([start[0, 3], start[1, 3], -0.02], [0.5, 0.5, 0.02]).add_box(mid, [0.03] * 3)
    return q0, targets, obstacles


def trajopt_section(seeds: int, horizon: int = 50, dt: float = 0.05) -> dict:
    from physflow.plan.rigid.ik import IKError, IKSolver
    from physflow.plan.rigid.robot_models import robot_model
    from physflow.plan.rigid.trajopt import TrajectoryOptimizer

    out = {}
    for uid in ("panda", "spot_arm"):
        model = robot_model(uid)
        ik = IKSolver(model.chain)
        for collisions in (False, True):
            opt = TrajectoryOptimizer(model.chain, horizon, dt=dt, q_rest=model.rest,
                                      spheres=model.spheres if collisions else None)
            times, cpu, ik_times, ok, iters = [], [], [], 0, []
            rng = np.random.default_rng(0)
            done = 0
            while done < seeds:
                q0, targets, obstacles = _trajopt_case(model, rng, horizon, dt)
                t0 = time.perf_counter()
                try:
                    q_end = ik.solve(targets[-1], seeds=q0[None], max_solutions=1).q
                except IKError:
                    continue
                ik_times.append(time.perf_counter() - t0)
                res = opt.solve(targets, q0, q_init=np.linspace(q0, q_end, horizon),
                                obstacles=obstacles if collisions else None)
                times.append(res.solve_time)
                cpu.append(res.solve_cpu_time)
                iters.append(res.iterations)
                ok += int(np.nanmax(res.position_error) <= 0.005 and np.degrees(np.nanmax(res.rotation_error)) <= 2
                          and res.max_constraint_violation <= 1e-3)
                done += 1
            key = f"{uid}/{'collision' if collisions else 'no_collision'}"
            out[key] = {"horizon": horizon, "spheres": len(model.spheres) if collisions else 0,
                        "median_ms": 1000 * float(np.median(times)), "p90_ms": 1000 * float(np.percentile(times, 90)),
                        "cpu_median_ms": 1000 * float(np.median(cpu)), "cpu_p90_ms": 1000 * float(np.percentile(cpu, 90)),
                        "median_iterations": float(np.median(iters)), "ik_end_median_ms": 1000 * float(np.median(ik_times)),
                        "within_5mm_2deg_and_constraints": ok / seeds, "runs": seeds}
            print(key, out[key], flush=True)
    return out


def task_section(tasks, robots, seeds: int) -> dict:
    import gymnasium as gym

    import physflow.tasks.envs  # noqa: F401  (registers the envs)
    from physflow.plan.rigid.grasp import object_points_from_depth
    from physflow.plan.types import PlanningError
    from reference_flow import reference_flow
    from physflow.plan.rigid.executor import RigidExecutor
    from physflow.run.joint_plan import execute_plan
    from physflow.run.observe import executor_observation

    out = {}
    for robot in robots:
        executor = RigidExecutor(robot)
        for task in tasks:
            env = gym.make(task, robot_uids=robot, obs_mode="none", control_mode="pd_joint_pos",
                           sensor_configs=dict(width=320, height=240))
            runs = []
            for seed in range(seeds):
                env.reset(seed=seed)
                t0 = time.perf_counter()
                obs = executor_observation(env)
                pts = object_points_from_depth(obs.depth, obs.object_mask, obs.K, obs.cam_to_world)
                flow = reference_flow(env.unwrapped.task_spec(), pts, seed=seed)
                try:
                    plan = executor.plan(obs, flow)
                except PlanningError as err:
                    runs.append({"seed": seed, "success": False, "failure": "planning", "reason": str(err)[:300]})
                    continue
                plan_s = time.perf_counter() - t0
                res = execute_plan(env, plan)
                runs.append({"seed": seed, "success": res.success, "failure": None if res.success else "execution",
                             "plan_s": plan_s, "timings": plan.timings,
                             "info": {k: float(np.asarray(v)) for k, v in res.info.items()}})
                print(robot, task, runs[-1]["seed"], runs[-1]["success"], flush=True)
            env.close()
            out[f"{robot}/{task}"] = {"success_rate": float(np.mean([r["success"] for r in runs])), "runs": runs}
    return out


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--json", required=True, help="output file")
    parser.add_argument("--seeds", type=int, default=10, help="seeds for the Kabsch and trajopt sections")
    parser.add_argument("--task-seeds", type=int, default=3, help="seeds per task and robot")
    parser.add_argument("--robots", nargs="+", default=["panda"], choices=["panda", "spot_arm"])
    parser.add_argument("--tasks", nargs="+", default=list(TASKS), choices=list(TASKS))
    parser.add_argument("--skip-tasks", action="store_true", help="only the Kabsch and trajopt sections")
    parser.add_argument("--only-tasks", action="store_true", help="only the task section")
    args = parser.parse_args()
    result = {"machine": {"cpu": platform.processor() or platform.machine(), "python": platform.python_version()}}
    if not args.only_tasks:
        result.update(kabsch=kabsch_section(args.seeds), trajopt=trajopt_section(args.seeds))
    if not args.skip_tasks:
        result["tasks"] = task_section(args.tasks, args.robots, args.task_seeds)
    with open(args.json, "w") as fh:
        json.dump(result, fh, indent=2)
    print(json.dumps({k: v for k, v in result.items() if k != "tasks"}, indent=2))


if __name__ == "__main__":
    main()
