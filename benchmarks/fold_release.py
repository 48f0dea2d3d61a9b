"""FoldCloth's set-down and release: where the moved corners lie before and after the gripper lets go.

Per seed, one run of a FoldCloth config as shipped (every oracle switch off). For scoring only,
the plant's towel is read at four moments: the MPC's last step (the gripper still holding the
edge where it laid it), the gripper just opened, risen, and the settle's end (the task's
evaluation). At each, each moved corner's offset from the corner it folds onto is split into
``along``, its part along the fold's axis toward the moving side (positive: short of the
corner; negative: past it), and ``distance``, the task's corner distance. The drawn towel's
values come with it (``hidden``). ``--undershoot`` sets the set-down
(``physflow.run.cloth.UNDERSHOOT``, the imagined fold's and the MPC's path's) for the run, so
one set-down can be weighed against another on tuning seeds.

    python benchmarks/fold_release.py --json benchmarks/results/fold_release_2p5cm_cpu.json --seeds 0 1 2 3 \
        --undershoot 0.025
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

HIDDEN_KEYS = ("spring_Y", "bend_ratio", "ground_friction", "particle_mass", "dashpot_damping")


def corner_offsets(u, axis: np.ndarray) -> dict:
    """The towel's moved corners against the corners they fold onto (the plant's truth)."""
    from physflow.tasks.cloth import corner_distances

    x = u.cloth_positions()
    pairs = u.geometry.corner_pairs()
    off = x[pairs[:, 1], :2] - x[pairs[:, 0], :2]
    return {"along_m": np.round(-(off @ axis), 4).tolist(),
            "distance_m": np.round(corner_distances(x, u.geometry), 4).tolist()}


class _ReleaseLog:
    """Wraps the fold's targets (its axis) and the plant's release and settle to log ``corner_offsets``."""

    def __init__(self):
        from physflow.run import cloth, plush

        self.cloth, self.plush, self.record = cloth, plush, {}
        self._saved = (cloth.fold_targets, plush.ManiSkillObjectPlant.release, plush.ManiSkillObjectPlant.settle)

    def __enter__(self):
        fold_targets, release, settle = self._saved
        record = self.record

        def logged_targets(targets, points, fold, grasp, *, grip_height):
            record["axis"] = np.asarray(fold.axis, float)
            return fold_targets(targets, points, fold, grasp, grip_height=grip_height)

        def logged_release(plant):  # the plant's own release, the corners logged once the gripper is open
            axis, driver = record["axis"], plant.driver
            record["held"] = corner_offsets(plant.u, axis)
            record["hidden"] = {k: float(plant.u.hidden_plant()[k]) for k in HIDDEN_KEYS}
            set_gripper = driver.set_gripper

            def logged_gripper(closed, steps=10):
                set_gripper(closed, steps=steps)
                record["opened"] = corner_offsets(plant.u, axis)

            driver.set_gripper = logged_gripper
            try:
                release(plant)
            finally:
                del driver.set_gripper
            record["risen"] = corner_offsets(plant.u, axis)

        def logged_settle(plant, steps, at_rest=None):
            waited = settle(plant, steps, at_rest)
            record["settled"] = corner_offsets(plant.u, record["axis"])
            return waited

        self.cloth.fold_targets = logged_targets
        self.plush.ManiSkillObjectPlant.release = logged_release
        self.plush.ManiSkillObjectPlant.settle = logged_settle
        return self.record

    def __exit__(self, *exc):
        self.cloth.fold_targets, self.plush.ManiSkillObjectPlant.release, self.plush.ManiSkillObjectPlant.settle = \
            self._saved


def run_seed(config: Path, seed: int, undershoot: float) -> dict:
    from physflow.run import cloth
    from physflow.run.config import load_config
    from physflow.run.runner import run_task

    cfg = load_config(config).with_overrides(seed=seed)
    start, shipped = time.time(), cloth.UNDERSHOOT
    cloth.UNDERSHOOT = float(undershoot)
    try:
        with tempfile.TemporaryDirectory() as tmp, _ReleaseLog() as record:
            results, _ = run_task(cfg, out_dir=Path(tmp) / "run", show_progress=False)
    finally:
        cloth.UNDERSHOOT = shipped
    record.pop("axis", None)
    return {"seed": seed, "undershoot_m": float(undershoot), "success": bool(results.get("success")),
            "privileged": results.get("privileged"), **record, "seconds": round(time.time() - start, 1)}


def main(argv=None) -> int:
    sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
    from machine import cpu_name

    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--config", type=Path, default=Path("tasks/configs/fold_cloth_panda.yaml"))
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2, 3])
    ap.add_argument("--undershoot", type=float, nargs="+", default=None,
                    help="set-downs [m] short of the far edge's middle (default: the shipped UNDERSHOOT)")
    ap.add_argument("--json", type=Path, default=None)
    args = ap.parse_args(argv)
    from physflow.run.cloth import UNDERSHOOT

    trials = []
    for undershoot in args.undershoot or [UNDERSHOOT]:
        for seed in args.seeds:
            trials.append(run_seed(args.config, seed, undershoot))
            print(json.dumps(trials[-1]), flush=True)
    out = {"machine": cpu_name(), "load_average": [round(v, 2) for v in os.getloadavg()],
           "config": str(args.config), "trials": trials}
    if args.json is not None:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(out, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
