"""Rigid executor benchmark: Kabsch accuracy vs outliers, trajopt solve times, task success.

    python benchmarks/rigid_executor.py --json out.json [--seeds 10] [--cases 30] [--no-reference]
        [--task-seeds 3] [--robots panda spot_arm] [--tasks PhysflowPlaceCup-v1 ...]
        [--skip-tasks | --only-tasks]

Sections of the JSON: ``machine`` (CPU, versions, load average at start and end), ``kabsch``
(rotation [deg] / translation [mm] errors per outlier fraction, RANSAC and plain), ``trajopt``
(per robot, T = 50: the LM optimiser without and with collision terms, wall and CPU time
median / p90 [ms]; with them, IPOPT's labels: the feasible fraction, the fraction of feasible
cases the optimiser solves within 5 mm / 2 deg with every constraint met, both solvers' times
on the feasible cases, the median CPU speed-up and relative cost gap at the base weights;
``replan_5mm``: the solved cases again with the targets moved 5 mm, from the interpolation
(cold) and from the previous trajectory (warm)), ``tasks`` (success per task and robot over
seeds, with the flow of each scene's reference motion).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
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


def _stats(values) -> dict:
    """median and p90 [ms] of times [s]."""
    v = 1000 * np.asarray(values, float)
    return {"median_ms": float(np.median(v)), "p90_ms": float(np.percentile(v, 90))} if len(v) else {}


TOLERANCE = (0.005, np.radians(2.0))  # [m], [rad]: "solved" means every waypoint within these


def _trajopt_rows(model, cases: int, horizon: int, dt: float, reference: bool) -> list[dict]:
    """``cases`` solved problems of ``_trajopt_case``: the LM optimiser without and with collision
    terms, the re-plan for targets moved 5 mm (cold and warm), IPOPT (if ``reference``)."""
    from physflow.plan.rigid.ik import IKError, IKSolver
    from physflow.plan.rigid.trajopt import TrajectoryOptimizer
    from physflow.plan.rigid.trajopt_reference import ReferenceTrajectorySolver

    tol = dict(position_tolerance=TOLERANCE[0], rotation_tolerance=TOLERANCE[1])
    ik = IKSolver(model.chain)
    free = TrajectoryOptimizer(model.chain, horizon, dt=dt, q_rest=model.rest)
    opt = TrajectoryOptimizer(model.chain, horizon, dt=dt, q_rest=model.rest, spheres=model.spheres)
    # IPOPT aims 2 % inside the tolerances so that its optimum passes the same strict check.
    ref = ReferenceTrajectorySolver(opt, position_tolerance=0.98 * TOLERANCE[0], rotation_tolerance=0.98 * TOLERANCE[1])
    rng = np.random.default_rng(0)
    rows = []
    while len(rows) < cases:
        q0, targets, obstacles = _trajopt_case(model, rng, horizon, dt)
        t0 = time.perf_counter()
        try:
            q_end = ik.solve(targets[-1], seeds=q0[None], max_solutions=1).q
        except IKError:
            continue
        init = np.linspace(q0, q_end, horizon)
        row = {"ik_s": time.perf_counter() - t0, "free": free.solve(targets, q0, q_init=init),
               "lm": opt.solve(targets, q0, q_init=init, obstacles=obstacles, **tol),
               "start_clearance": opt.clearance(np.tile(q0, (horizon, 1)), obstacles)}
        row["lm_cost"] = opt.cost(row["lm"].q, opt.problem(targets, q0, q_init=init, obstacles=obstacles))
        # A re-plan: the targets moved 5 mm (an object pushed while grasped), phased in over the first
        # 10 steps (the start is fixed), solved from the interpolation and from the previous plan.
        moved = targets.copy()
        moved[:, :3, 3] += np.minimum(np.arange(horizon) / 10, 1)[:, None] * [0.004, -0.003, 0.0]
        row["cold"], row["warm"] = (opt.solve(moved, q0, q_init=q, obstacles=obstacles, **tol)
                                    for q in (init, row["lm"].q))
        if reference:
            row["ipopt"] = ref.solve(targets, q0, q_init=init, obstacles=obstacles)
        rows.append(row)
        print(model.uid, len(rows), row["lm"].status, f"{row['lm'].solve_cpu_time * 1000:.1f} ms",
              reference and row["ipopt"].status, flush=True)
    return rows


def _errors(result) -> dict:
    return {"max_position_error_mm": 1000 * float(np.nanmax(result.position_error)),
            "max_rotation_error_deg": float(np.degrees(np.nanmax(result.rotation_error))),
            "min_clearance_mm": 1000 * result.min_clearance, "status": result.status}


def _trajopt_summary(rows: list[dict], reference: bool) -> dict:
    """The section's figures for one robot (see the module docstring)."""
    lm_ok = np.array([r["lm"].within(*TOLERANCE) for r in rows])
    solved = [r for r, ok in zip(rows, lm_ok) if ok]
    out = {
        "ik_end_median_ms": 1000 * float(np.median([r["ik_s"] for r in rows])),
        "no_collision": {"within_5mm_2deg": float(np.mean([r["free"].within(*TOLERANCE) for r in rows])),
                         "wall": _stats([r["free"].solve_time for r in rows]),
                         "cpu": _stats([r["free"].solve_cpu_time for r in rows]),
                         "median_iterations": float(np.median([r["free"].iterations for r in rows]))},
        "collision": {"within_5mm_2deg_all_cases": float(lm_ok.mean()),
                      "start_within_margin": int(sum(r["start_clearance"] < -1e-3 for r in rows)),
                      "wall": _stats([r["lm"].solve_time for r in rows]),
                      "cpu": _stats([r["lm"].solve_cpu_time for r in rows]),
                      "median_iterations": float(np.median([r["lm"].iterations for r in rows]))},
        "replan_5mm": {name: {"cpu": _stats([r[name].solve_cpu_time for r in solved]),
                              "median_iterations": float(np.median([r[name].iterations for r in solved])),
                              "within_5mm_2deg": float(np.mean([r[name].within(*TOLERANCE) for r in solved]))}
                       for name in ("cold", "warm")} if solved else {},
    }
    if not reference:
        return out
    feasible = np.array([r["ipopt"].within(*TOLERANCE) for r in rows])
    fea = [r for r, f in zip(rows, feasible) if f]
    both = [r for r, f, ok in zip(rows, feasible, lm_ok) if f and ok]
    statuses = [r["ipopt"].status for r in rows]
    out["collision"].update({
        "feasible_fraction": float(feasible.mean()),
        "ipopt_status_counts": {k: statuses.count(k) for k in sorted(set(statuses))},
        "solved_fraction_of_feasible": float(lm_ok[feasible].mean()) if feasible.any() else None,
        "solved_but_not_feasible_by_ipopt": int((lm_ok & ~feasible).sum()),
        "lm_on_feasible": {"wall": _stats([r["lm"].solve_time for r in fea]),
                           "cpu": _stats([r["lm"].solve_cpu_time for r in fea])},
        "ipopt_on_feasible": {"wall": _stats([r["ipopt"].solve_time for r in fea]),
                              "cpu": _stats([r["ipopt"].solve_cpu_time for r in fea]),
                              "median_iterations": float(np.median([r["ipopt"].iterations for r in fea]))
                              if fea else None},
        "speedup_cpu_median": float(np.median([r["ipopt"].solve_cpu_time / r["lm"].solve_cpu_time for r in both]))
        if both else None,
        "cost_gap_median": float(np.median([(r["lm_cost"] - r["ipopt"].cost) / r["ipopt"].cost for r in both]))
        if both else None,
        "unsolved_feasible": [{"case": i, **_errors(r["lm"])} for i, (r, f, ok) in enumerate(zip(rows, feasible, lm_ok))
                              if f and not ok],
    })
    out["per_case"] = [{"feasible": bool(f), "solved": bool(ok), "lm_cpu_ms": 1000 * r["lm"].solve_cpu_time,
                        "ipopt_cpu_ms": 1000 * r["ipopt"].solve_cpu_time, "ipopt_status": r["ipopt"].status,
                        "start_clearance_mm": 1000 * r["start_clearance"]}
                       for r, f, ok in zip(rows, feasible, lm_ok)]
    return out


def trajopt_section(cases: int, robots=("panda", "spot_arm"), horizon: int = 50, dt: float = 0.05,
                    reference: bool = True) -> dict:
    """Per robot: the LM optimiser on ``cases`` problems without and with collisions; with them,
    IPOPT (``trajopt_reference``) from the same initialisation says which are feasible (a
    trajectory within 5 mm / 2 deg and every margin met) and how long it takes there."""
    from physflow.plan.rigid.robot_models import robot_model

    out = {}
    for uid in robots:
        model = robot_model(uid)
        out[uid] = {"horizon": horizon, "dt_s": dt, "cases": cases, "spheres": len(model.spheres),
                    **_trajopt_summary(_trajopt_rows(model, cases, horizon, dt, reference), reference)}
        print(uid, json.dumps({k: v for k, v in out[uid].items() if k != "per_case"}, indent=1), flush=True)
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
    parser.add_argument("--seeds", type=int, default=10, help="seeds for the Kabsch section")
    parser.add_argument("--cases", type=int, default=30, help="trajectory-optimisation problems per robot")
    parser.add_argument("--no-reference", action="store_true", help="leave out IPOPT (no feasibility labels)")
    parser.add_argument("--task-seeds", type=int, default=3, help="seeds per task and robot")
    parser.add_argument("--robots", nargs="+", default=["panda", "spot_arm"], choices=["panda", "spot_arm"])
    parser.add_argument("--tasks", nargs="+", default=list(TASKS), choices=list(TASKS))
    parser.add_argument("--skip-tasks", action="store_true", help="only the Kabsch and trajopt sections")
    parser.add_argument("--only-tasks", action="store_true", help="only the task section")
    args = parser.parse_args()
    import casadi

    from machine import cpu_name

    result = {"machine": {"cpu": cpu_name(), "python": platform.python_version(), "numpy": np.__version__,
                          "casadi": casadi.__version__, "load_average_start": list(os.getloadavg())},
              "command": "python benchmarks/rigid_executor.py " + " ".join(sys.argv[1:])}
    if not args.only_tasks:
        result.update(kabsch=kabsch_section(args.seeds),
                      trajopt=trajopt_section(args.cases, robots=args.robots, reference=not args.no_reference))
    if not args.skip_tasks:
        result["tasks"] = task_section(args.tasks, args.robots, args.task_seeds)
    result["machine"]["load_average_end"] = list(os.getloadavg())
    with open(args.json, "w") as fh:
        json.dump(result, fh, indent=2)
    print(json.dumps({k: v for k, v in result.items() if k != "tasks"}, indent=2))


if __name__ == "__main__":
    main()
