"""A custom object through the physflow pipeline: an L-shaped bracket (not one of the six tasks).

1. write the bracket as a mesh file (stand-in for your own OBJ/STL/PLY);
2. turn it into a rigid physflow object with a convex-decomposition collision model;
3. put it on the table of the physflow scene with a start and a goal pose;
4. run observe -> imagined video -> 3D flow -> grasp -> execution -> evaluation with the Panda.

Also shows the deformable side: the same bracket as a spring-mass object (particles and springs
as PhysTwin builds them), dropped onto the table by the physflow simulator.

    python examples/custom_object.py [--out out/custom_bracket] [--fast]
"""

import argparse
import tempfile
from pathlib import Path

import numpy as np
import trimesh

from physflow.sim.objects import deformable_from_mesh, rigid_from_mesh


def bracket_mesh(path: Path) -> Path:
    """An L bracket: 9 x 3 cm and 3 x 7 cm arms, 4 cm tall, as an OBJ file."""
    long_arm = trimesh.creation.box([0.09, 0.03, 0.04])
    long_arm.apply_translation([0.0, 0.0, 0.02])
    short_arm = trimesh.creation.box([0.03, 0.07, 0.04])
    short_arm.apply_translation([0.03, 0.05, 0.02])
    trimesh.util.concatenate([long_arm, short_arm]).export(path)
    return path


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="out/custom_bracket")
    ap.add_argument("--fast", action="store_true", help="small budgets (tests)")
    args = ap.parse_args(argv)
    mesh_file = bracket_mesh(Path(tempfile.mkdtemp()) / "bracket.obj")

    # Deformable: a spring-mass bracket, simulated falling onto the table (z = 0).
    from physflow.sim import SimParams, Solver

    soft = deformable_from_mesh(mesh_file, spacing=0.01, spring_radius=0.018, stiffness=2e3)
    model = soft.translated([0, 0, 0.05]).builder.finalize("cpu", params=SimParams(dt=1e-4, substeps=333))
    state, control = model.state(), model.control()
    Solver(model).simulate(state, control, frames=15)
    lowest = state.positions()[0][:, 2].min()
    print(f"deformable bracket: {len(soft.particles)} particles, {len(soft.springs)} springs; "
          f"after 0.5 s its lowest particle is at z = {lowest * 1e3:.1f} mm")

    # Rigid: the bracket moved across the table by the Panda, the whole physflow pipeline.
    from physflow.run.custom import run_custom_rigid

    bracket = rigid_from_mesh(mesh_file, name="bracket", collision="convex", max_hulls=4)
    budget = {"flow": {"candidates": 1, "frame_count": 31, "fps": 12.0,
              "track_grid": 16}, "execution": {"video": False}} if args.fast else {"flow": {"candidates": 2}}
    results, folder = run_custom_rigid(bracket, start=(-0.06, -0.10, 0.4), goal=(0.06, 0.12, 0.0, 0.4),
                                       robot="panda", seed=0, out_dir=args.out, config=budget,
                                       show_progress=not args.fast)
    err = results["metrics"]["position_error"]
    print(f"rigid bracket: success={results['success']} position error {err * 100:.1f} cm "
          f"(failure class: {results['failure_class']}); run folder {folder}")
    return results


if __name__ == "__main__":
    main()
