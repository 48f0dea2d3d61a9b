"""Deformable MPC benchmark: rope straightening with the correspondence vs the Chamfer cost,
and the PhysTwin-MPC planning budget.

    python benchmarks/mpc_rope.py --json out.json [--device cpu|cuda:0] [--seeds 10]
    python benchmarks/mpc_rope.py --budget phystwin --json out.json --device cuda:0
    python benchmarks/mpc_rope.py --budget phystwin --samples 4 --iterations 1 --frames 2 --json out.json

``--budget straighten`` (default): for each seed a light chain (40 particles, 0.4 m, dt 1 ms,
33 substeps per frame) starts in a random curve; its target flow is the simulated straightening
pull (``physflow.plan.deformable.rope_model``). The closed-loop MPC runs once with each cost and reports
the final mean particle error to the flow's last frame [m], straightness (end-to-end / length),
success (final error < 1 cm) and seconds per MPC step, with samples x horizon x substeps.

``--budget phystwin``: one MPPI optimisation on the reference rope (432 particles, dt 5e-5,
667 substeps per frame) of ``--samples`` (100) x ``--iterations`` (25) x ``--frames`` (120) in
B batched worlds, timed (PhysTwin-MPC: 87.6 s batched on a GPU, 2,305 s serial). Smaller
values give a CPU smoke run; the JSON says which were used.
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
import sys
import time

import numpy as np

from machine import card_name as machine


def straighten(args) -> dict:
    from physflow.plan.deformable.executor import DeformableExecutor
    from physflow.plan.deformable.settings import DeformableMPCConfig
    from physflow.plan.deformable.rope_rollout import GrippedRope
    from physflow.plan.deformable.rope_model import end_to_end_ratio, make_scenario

    records = {"correspondence": [], "chamfer": []}
    config = None
    for seed in range(args.seeds):
        scenario = make_scenario(seed)
        goal = scenario.flow_points[-1]
        for cost in records:
            config = DeformableMPCConfig(planner=args.planner, cost=cost, num_samples=args.samples or 32,
                                         iterations=args.iterations or 3, horizon=5, frames_per_step=3,
                                         max_step=0.04, extra_steps=3, seed=seed)
            executor = DeformableExecutor(scenario.builder, scenario.flow, config=config, params=scenario.params,
                                          device=args.device)
            plant = GrippedRope(scenario.builder, worlds=1, params=scenario.params, device=args.device,
                                frames_per_step=config.frames_per_step)
            log = executor.run(plant).as_arrays()
            error = np.linalg.norm(log["positions"][-1] - goal, axis=1).mean()
            start_error = np.linalg.norm(log["positions"][0] - goal, axis=1).mean()
            records[cost].append({
                "seed": seed, "initial_error_m": float(start_error), "final_error_m": float(error),
                "initial_straightness": end_to_end_ratio(log["positions"][0], scenario.length),
                "flow_final_straightness": end_to_end_ratio(goal, scenario.length),
                "final_straightness": end_to_end_ratio(log["positions"][-1], scenario.length),
                "success": bool(error < 0.01), "steps": int(len(log["actions"])),
                "seconds_per_step": float(np.mean(log["step_seconds"][1:])),  # first step compiles
            })
            r = records[cost][-1]
            print(f"seed {seed} {cost:>14}: error {start_error:.4f} -> {error:.4f} m, straightness "
                  f"{r['initial_straightness']:.3f} -> {r['final_straightness']:.3f}, "
                  f"{r['seconds_per_step']:.3f} s/step", flush=True)
    params = scenario.params
    summary = {
        cost: {
            "mean_final_error_m": float(np.mean([r["final_error_m"] for r in rs])),
            "mean_error_reduction": float(np.mean([1 - r["final_error_m"] / r["initial_error_m"] for r in rs])),
            "mean_final_straightness": float(np.mean([r["final_straightness"] for r in rs])),
            "success_rate": float(np.mean([r["success"] for r in rs])),
            "mean_seconds_per_step": float(np.mean([r["seconds_per_step"] for r in rs])),
        }
        for cost, rs in records.items()
    }
    return {
        "rope": {"particles": 40, "length_m": 0.4, "dt": params.dt, "substeps_per_frame": params.substeps},
        "mpc": {"planner": config.planner, "samples": config.num_samples, "iterations": config.iterations,
                "horizon_steps": config.horizon, "frames_per_step": config.frames_per_step,
                "substeps_per_step": config.frames_per_step * params.substeps,
                "particle_substeps_per_step": 40 * config.num_samples * config.iterations * config.horizon
                * config.frames_per_step * params.substeps},
        "summary": summary, "per_seed": records,
    }


def phystwin_budget(args) -> dict:
    from physflow.plan.deformable.executor import DeformableExecutor
    from physflow.plan.deformable.settings import DeformableMPCConfig
    from physflow.plan.deformable.rope_rollout import RopeObservation
    from physflow.sim import SimParams, reference_rope

    samples, iterations, frames = args.samples or 100, args.iterations or 25, args.frames
    frames_per_step = args.frames_per_step
    if frames % frames_per_step:
        raise SystemExit(f"--frames {frames} must be a multiple of --frames-per-step {frames_per_step}")
    builder = reference_rope()
    params = SimParams()  # PhysTwin: dt 5e-5, 667 substeps per frame
    rest = builder.positions()
    # timing only: the target flow slides the rope 5 cm sideways over the horizon
    seconds = frames * params.frame_dt
    t = np.linspace(0.0, 1.0, frames + 1)[:, None, None]
    flow = (rest[None] + t * np.array([0.0, 0.05, 0.0]), np.ones((frames + 1, len(rest)), bool), frames / seconds)
    config = DeformableMPCConfig(planner="mppi", num_samples=samples, iterations=iterations,
                                 horizon=frames // frames_per_step, frames_per_step=frames_per_step,
                                 max_step=0.004 * frames_per_step, association="identity", grasp_particle=0,
                                 seed=0, gripper=_phystwin_gripper())
    executor = DeformableExecutor(builder, flow, config=config, params=params, device=args.device)
    obs = RopeObservation(rest, rest[0])
    executor.start(obs)
    executor.grasp(obs)
    executor.rope.rollout(obs, np.zeros((1, 1, 3)))  # compile and load the kernels once
    start = time.perf_counter()
    executor.step(obs)
    wall = time.perf_counter() - start
    work = samples * iterations * frames * params.substeps * len(rest)
    print(f"PhysTwin budget {samples} x {iterations} x {frames} frames: {wall:.2f} s "
          f"({work / wall / 1e6:.1f} M particle-substeps/s)", flush=True)
    return {
        "samples": samples, "iterations": iterations, "frames": frames, "frames_per_step": frames_per_step,
        "particles": len(rest), "springs": executor.rope.model.spring_count, "dt": params.dt,
        "substeps_per_frame": params.substeps, "seconds": wall, "particle_substeps_per_s": work / wall,
        "full_budget": (samples, iterations, frames) == (100, 25, 120),
        "anchor_seconds": {"phystwin_batched_gpu": 87.6, "phystwin_serial": 2305.0},
    }


def _phystwin_gripper():
    from physflow.plan.deformable.gripper import GripperSpec

    return GripperSpec(half_size=0.01, grasp_radius=0.04, max_neighbours=50)  # PhysTwin controller settings


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--json", required=True, help="output file")
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--budget", choices=["straighten", "phystwin"], default="straighten")
    parser.add_argument("--seeds", type=int, default=10)
    parser.add_argument("--planner", choices=["mppi", "icem"], default="mppi")
    parser.add_argument("--samples", type=int, default=None, help="default 32 (straighten) / 100 (phystwin)")
    parser.add_argument("--iterations", type=int, default=None, help="default 3 (straighten) / 25 (phystwin)")
    parser.add_argument("--frames", type=int, default=120, help="phystwin: horizon in frames")
    parser.add_argument("--frames-per-step", type=int, default=4, help="phystwin: frames per action step")
    args = parser.parse_args(argv)
    if args.seeds < 1:
        parser.error("--seeds must be >= 1")

    import warp as wp

    wp.config.quiet = True
    wp.init()
    result = straighten(args) if args.budget == "straighten" else phystwin_budget(args)
    out = {
        "benchmark": "mpc_rope", "budget": args.budget, "device": args.device, "machine": machine(args.device),
        "date": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
        "warp": wp.__version__, "result": result,
    }
    tmp = args.json + ".tmp"
    with open(tmp, "w") as f:
        json.dump(out, f, indent=2)
    os.replace(tmp, args.json)
    return 0


if __name__ == "__main__":
    sys.exit(main())
