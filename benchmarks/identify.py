"""System identification on simulated rope observations: recovered globals, held-out error, seconds.

    python benchmarks/identify.py --json out.json [--halves 5] [--cma-iterations 60] [--regions 2] [--epochs 4]

A 40-particle rope with hidden dashpot, drag, ground friction and stiffness (optionally its far
half ``--halves`` times stiffer) is observed along a training path. Identification starts from a
guess off by 3x (stiffness and drag too high, dashpot and friction too low) and runs stage 1
(CMA-ES; for the halves rope also over two stiffness regions) then stage 2 (Adam on per-spring
log Y through wp.Tape, one frame per tape), with ``recovery_config``'s settings unless an option
overrides them. The JSON holds one {"param", "true", "initial", "fitted", "rel_error"} row per
global and per rope half (median spring Y, in "half_median_Y"), the tracking errors
[m] on the training and on a held-out path (a different controller path) before and after, and
the seconds per stage on this machine.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import logging
import sys

from machine import cpu_name


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--json", required=True, help="output file")
    ap.add_argument("--halves", type=float, default=1.0, help="stiffness ratio of the far half (1: uniform)")
    ap.add_argument("--frames", type=int, default=36, help="observed frames (31.25 fps)")
    ap.add_argument("--cma-iterations", type=int, default=None)
    ap.add_argument("--population", type=int, default=None)
    ap.add_argument("--epochs", type=int, default=None, help="stage-2 epochs")
    ap.add_argument("--lr", type=float, default=None, help="stage-2 Adam learning rate of log Y (and of the globals)")
    ap.add_argument("--rounds", type=int, default=None, help="stage 1 + 2 rounds (PhysTwin: 1)")
    ap.add_argument("--window", type=int, default=None, help="frames per taped window (PhysTwin: 1; 0: whole motion)")
    ap.add_argument("--smoothing", type=float, default=None, help="per-spring gradient smoothing length [m]")
    ap.add_argument("--lr-decay", type=float, default=None, help="learning-rate factor per stage-2 epoch")
    ap.add_argument("--regions", type=int, default=None, help="stage-1 stiffness regions (0: one global Y)")
    ap.add_argument("--stage2-globals", default=None, help="comma-separated globals stage 2 also fits, "
                    "e.g. dashpot_damping,drag_damping")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--progress", action="store_true", help="tqdm bars")
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(message)s")

    from physflow.sim.identify import identify
    from physflow.sim.identify.synthetic import (initial_guess, recovery_config, recovery_report, recovery_space,
                                                 rope_problem)

    problem = rope_problem(frames=args.frames, halves_ratio=args.halves)
    initial = initial_guess(problem, 3.0)
    overrides = {"cma_iterations": args.cma_iterations, "cma_population": args.population,
                 "adam_epochs": args.epochs, "adam_lr": args.lr, "global_lr": args.lr, "rounds": args.rounds,
                 "window_frames": args.window, "smoothing_length": args.smoothing, "lr_decay": args.lr_decay,
                 "stiffness_regions": args.regions,
                 "stage2_globals": None if args.stage2_globals is None else
                 tuple(n for n in args.stage2_globals.split(",") if n)}
    config = dataclasses.replace(recovery_config(args.halves != 1.0, seed=args.seed, progress=args.progress),
                                 **{k: v for k, v in overrides.items() if v is not None})
    result = identify(problem.guess_builder(initial["spring_Y"]), problem.train, params=problem.params,
                      space=recovery_space(), initial=initial, config=config)
    report = recovery_report(problem, initial, result)
    out = {
        "benchmark": "identify",
        "machine": cpu_name(),
        "rope": {"particles": problem.builder.particle_count, "springs": problem.builder.spring_count,
                 "frames": args.frames, "dt": problem.params.dt, "substeps": problem.params.substeps,
                 "halves_ratio": args.halves},
        "config": {"cma_iterations": config.cma_iterations, "population": config.cma_population,
                   "cma_sigma": config.cma_sigma, "epochs": config.adam_epochs, "adam_lr": config.adam_lr,
                   "window_frames": config.window_frames, "rounds": config.rounds, "seed": config.seed,
                   "smoothing_length": config.smoothing_length, "lr_decay": config.lr_decay,
                   "stiffness_regions": config.stiffness_regions, "stage2_globals": list(config.stage2_globals)},
        "params": report["params"],
        "half_median_Y": report["half_median_Y"],
        "tracking_error_m": report["tracking_error_m"],
        "seconds": {"stage1": result.info["stage1_seconds"], "stage2": result.info["stage2_seconds"]},
        "stage1_history": result.info["stage1_history"],
        "stage2_history": result.info["stage2_history"],
    }
    with open(args.json, "w") as fh:
        json.dump(out, fh, indent=2)
    print(_table(out))
    return 0


def _table(out: dict) -> str:
    lines = ["| param | true | initial | fitted | rel. error |", "|---|---|---|---|---|"]
    for r in out["params"] + out["half_median_Y"]:
        lines.append(f"| {r['param']} | {r['true']:.4g} | {r['initial']:.4g} | {r['fitted']:.4g} | "
                     f"{100 * r['rel_error']:.1f} % |")
    e, s = out["tracking_error_m"], out["seconds"]
    lines.append(f"held-out tracking error: initial {1e3 * e['heldout_initial']:.2f} mm, after stage 1 "
                 f"{1e3 * e['heldout_stage1']:.2f} mm, fitted {1e3 * e['heldout_fitted']:.2f} mm (train "
                 f"{1e3 * e['train_initial']:.2f} / {1e3 * e['train_stage1']:.2f} / {1e3 * e['train_fitted']:.2f} mm); "
                 f"stage 1 {s['stage1']:.1f} s, stage 2 {s['stage2']:.1f} s")
    return "\n".join(lines)


if __name__ == "__main__":
    sys.exit(main())
