"""Planning solvers against the explicit reference: deviation after 1 s of a scripted drag vs speed-up.

    python benchmarks/solver_accuracy.py --json out.json

The PhysTwin reference rope (432 particles, ~6,100 springs, Y = 3e4) lies on the table; a
gripper of 8 controller points on a ±1 cm cube grasps one end, lifts it 4 cm (0.2 s) and drags
it sideways at 0.2 m/s (0.8 s). The reference is the explicit solver at dt = 5e-5 s (physflow's
"warp" backend, which equals the NumPy reference); each planning configuration (Newton's
XPBD or VBD through physflow's "newton" backend, at a larger dt) runs the same 30 frames. A
record gives the mean and max particle distance [mm] to the reference at t = 1 s, the wall
time per simulated second and the speed-up over the explicit Newton SemiImplicit solver
(physflow's "newton" backend at dt = 5e-5 s, the same code path) and over the fastest explicit
physflow run. A configuration that diverges is recorded as such.
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
import sys
import time

import numpy as np

from machine import cpu_name

FRAMES = 30
SUBSTEPS = 667          # reference substeps per frame (PhysTwin: dt 5e-5 at 30 fps)
REF_DT = 5e-5
FRAME_DT = SUBSTEPS * REF_DT
LIFT_FRAMES, LIFT_SPEED, DRAG_SPEED = 6, 0.2, 0.2   # [frames], [m/s], [m/s]
# (solver, substeps per frame, iterations); dt = FRAME_DT / substeps; "explicit" is the --fast
# backend (the explicit solver) at that dt, iterations ignored
DEFAULT_CONFIGS = "xpbd:333:2,xpbd:133:4,xpbd:67:8,vbd:67:5,vbd:33:10,vbd:17:20"


def drag_scene(params):
    """The reference rope on the table with an 8-point gripper at its -x end; returns the model."""
    from physflow.sim import reference_rope

    b = reference_rope(height=0.005)
    tcp = np.array([-0.235, 0.0, 0.015])
    for dx in (-0.01, 0.01):
        for dy in (-0.01, 0.01):
            for dz in (-0.01, 0.01):
                c = b.add_controller(tcp + (dx, dy, dz))
                b.attach_controller(c, radius=0.02, max_neighbours=20)
    return b.finalize("cpu", params=params)


def gripper_velocity(frame: int) -> np.ndarray:
    """Velocity [m/s] of every gripper point during ``frame``: lift, then drag along +y."""
    v = (0.0, 0.0, LIFT_SPEED) if frame < LIFT_FRAMES else (0.0, DRAG_SPEED, 0.0)
    return np.tile(v, (8, 1))


def run(backend: str, substeps: int, **options):
    """Positions (432, 3) after FRAMES frames, and the wall time [s]; raises SimulationDivergedError."""
    from physflow.sim import SimParams, Solver

    params = SimParams(dt=FRAME_DT / substeps, substeps=substeps)
    model = drag_scene(params)
    state, control = model.state(), model.control()
    solver = Solver(model, backend=backend, **options)
    control.set_controller_velocity(gripper_velocity(0))
    solver.simulate(model.state(), control, frames=1)  # compile / load kernels outside the timing
    start = time.perf_counter()
    for frame in range(FRAMES):
        control.set_controller_velocity(gripper_velocity(frame))
        solver.simulate(state, control, frames=1)
    return state.positions()[0], time.perf_counter() - start


def main(argv=None) -> int:
    from physflow.sim import SimulationDivergedError

    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--configs", default=DEFAULT_CONFIGS, help="solver:substeps:iterations,...")
    ap.add_argument("--fast", default="taichi", help="fastest explicit physflow backend to compare with")
    ap.add_argument("--json", required=True, help="output file")
    args = ap.parse_args(argv)
    load_start = os.getloadavg()
    ref_q, ref_t = run("warp", SUBSTEPS)
    _, newton_t = run("newton", SUBSTEPS)
    fast_q, fast_t = run(args.fast, SUBSTEPS)
    assert np.abs(fast_q - ref_q).max() < 1e-3, "explicit backends disagree"
    print(f"explicit dt {REF_DT:g}: warp {ref_t:.2f} s, newton semi-implicit {newton_t:.2f} s, "
          f"{args.fast} {fast_t:.2f} s per simulated second; rope end moved "
          f"{np.linalg.norm(ref_q[:6].mean(0) - drag_scene_start()[:6].mean(0)) * 1e3:.0f} mm", flush=True)
    records = [{"solver": "semi_implicit (reference)", "dt": REF_DT, "iterations": None, "diverged": False,
                "mean_mm": 0.0, "max_mm": 0.0, "seconds": newton_t, "speedup_vs_newton_explicit": 1.0,
                "speedup_vs_fastest_explicit": fast_t / newton_t}]
    for item in args.configs.split(","):
        name, substeps, iterations = item.split(":")
        dt = FRAME_DT / int(substeps)
        rec = {"solver": name, "dt": dt, "iterations": int(iterations)}
        try:
            q, sec = (run(args.fast, int(substeps)) if name == "explicit"
                      else run("newton", int(substeps), solver=name, iterations=int(iterations)))
            d = np.linalg.norm(q - ref_q, axis=1) * 1e3
            rec.update(diverged=False, mean_mm=float(d.mean()), max_mm=float(d.max()), seconds=sec,
                       speedup_vs_newton_explicit=newton_t / sec, speedup_vs_fastest_explicit=fast_t / sec)
            print(f"{name:5s} dt {dt:.2e} it {iterations:>3s}: mean {d.mean():7.2f} mm, max {d.max():7.2f} mm, "
                  f"{sec:6.2f} s, x{newton_t / sec:5.1f} vs newton explicit, x{fast_t / sec:5.2f} vs {args.fast}",
                  flush=True)
        except SimulationDivergedError as err:
            rec.update(diverged=True, error=str(err).split(":")[0])
            print(f"{name:5s} dt {dt:.2e} it {iterations:>3s}: diverged ({rec['error']})", flush=True)
        records.append(rec)
    out = {"date": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
           "command": " ".join(["solver_accuracy.py"] + (argv if argv is not None else sys.argv[1:])),
           "scene": "reference rope, 8-point gripper: lift 0.04 m then drag 0.16 m along +y, 30 frames of 1/30 s",
           "machine": cpu_name(), "load_average_start": [round(x, 2) for x in load_start],
           "load_average_end": [round(x, 2) for x in os.getloadavg()],
           "explicit_seconds": {"warp": ref_t, "newton": newton_t, args.fast: fast_t}, "records": records}
    tmp = args.json + ".tmp"
    with open(tmp, "w") as f:
        json.dump(out, f, indent=2)
    os.replace(tmp, args.json)
    return 0


def drag_scene_start() -> np.ndarray:
    from physflow.sim import reference_rope

    return reference_rope(height=0.005).positions()


if __name__ == "__main__":
    sys.exit(main())
