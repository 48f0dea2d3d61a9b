"""How far PhysTwin's controller damping moves the reference rope from physflow's default.

    python benchmarks/controller_damping.py --json out.json

The drag of ``solver_accuracy.py`` (the PhysTwin reference rope, an 8-point gripper lifting one
end 4 cm and dragging it sideways at 0.2 m/s) runs twice with PhysTwin's default parameters
(dashpot 100, controller Y 3e4, dt 5e-5 s, 667 substeps a frame): with
``SimParams.controller_damping = "relative"`` (the controller springs damp v_c − v_i) and
``"phystwin"`` (the controller's velocity taken as zero). A record gives, every 10 frames, the
mean and max particle distance [mm] between the two and the held end's lag behind the gripper.
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
import sys

import numpy as np

from solver_accuracy import FRAMES, drag_scene, gripper_velocity


def trajectories(convention: str) -> tuple[np.ndarray, np.ndarray]:
    """Particle positions (FRAMES + 1, 432, 3) and gripper centre (FRAMES + 1, 3) [m]."""
    from physflow.sim import SimParams, Solver

    model = drag_scene(SimParams(controller_damping=convention))
    state, control = model.state(), model.control()
    solver = Solver(model)
    q, grip = [state.positions()[0]], [state.controller_positions()[0].mean(axis=0)]
    for frame in range(FRAMES):
        control.set_controller_velocity(gripper_velocity(frame))
        solver.simulate(state, control, frames=1)
        q.append(state.positions()[0])
        grip.append(state.controller_positions()[0].mean(axis=0))
    return np.array(q, dtype=np.float64), np.array(grip, dtype=np.float64)


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--json", default=None, help="write the record here")
    args = ap.parse_args(argv)
    from machine import cpu_name

    runs = {c: trajectories(c) for c in ("relative", "phystwin")}
    (q_rel, grip), (q_pt, _) = runs["relative"], runs["phystwin"]
    held = np.linalg.norm(q_rel[0] - grip[0], axis=1).argsort()[:20]  # the particles nearest the gripper
    rows = []
    for frame in range(10, FRAMES + 1, 10):
        d = np.linalg.norm(q_rel[frame] - q_pt[frame], axis=1) * 1e3
        lag = {c: float(np.linalg.norm((runs[c][0][frame, held] - runs[c][1][frame]).mean(axis=0)
                                       - (runs[c][0][0, held] - runs[c][1][0]).mean(axis=0)) * 1e3)
               for c in runs}
        rows.append({"frame": frame, "mean_mm": float(d.mean()), "max_mm": float(d.max()),
                     "held_end_lag_mm": lag})
        print(f"frame {frame:3d}: relative vs phystwin mean {d.mean():.3f} mm, max {d.max():.3f} mm; "
              f"held end lag {lag['relative']:.3f} / {lag['phystwin']:.3f} mm")
    record = {"date": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
              "command": " ".join(["controller_damping.py"] + (argv if argv is not None else sys.argv[1:])),
              "machine": cpu_name(), "load_1min": os.getloadavg()[0],
              "scene": "reference rope, 8-point gripper: lift 0.04 m then drag along +y at 0.2 m/s, 1/30 s frames",
              "rows": rows}
    if args.json:
        tmp = args.json + ".tmp"
        with open(tmp, "w") as f:
            json.dump(record, f, indent=2)
        os.replace(tmp, args.json)
    return record


if __name__ == "__main__":
    main()
