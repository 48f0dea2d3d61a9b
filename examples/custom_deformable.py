"""Your own soft object through the physflow pipeline: a sponge (not one of the tasks) moved onto a goal.

1. write a sponge as a mesh file (stand-in for your own OBJ/STL/PLY): a 9 x 6 x 3.5 cm block;
2. turn it into a spring-mass object (particles and springs as PhysTwin builds them);
3. put it on the table of the physflow scene (``PhysflowCustomDeformable-v1``) with a start and
   a goal position;
4. run observe -> the twin from three depth sensors -> imagined carry -> 3D flow -> MPC on the
   twin -> release -> evaluation with the Panda. Nothing of the simulator's state is read
   (results.json ``privileged`` is []).

    python examples/custom_deformable.py [--out out/custom_sponge] [--robot panda|spot_arm] [--seed 0]
"""

import argparse
import tempfile
from pathlib import Path

import trimesh

from physflow.sim.objects import deformable_from_mesh


def sponge_mesh(path: Path) -> Path:
    """A 9 x 6 x 3.5 cm block, as an OBJ file."""
    trimesh.creation.box([0.09, 0.06, 0.035]).export(path)
    return path


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="out/custom_sponge")
    ap.add_argument("--robot", default="panda", choices=("panda", "spot_arm"))
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args(argv)
    from physflow.run.custom import run_custom_deformable

    mesh_file = sponge_mesh(Path(tempfile.mkdtemp()) / "sponge.obj")
    sponge = deformable_from_mesh(mesh_file, name="sponge", spacing=0.01, spring_radius=0.018, stiffness=5e3)
    results, folder = run_custom_deformable(sponge, start=(-0.10, -0.15, 0.3), goal=(-0.02, 0.10),
                                            physics={"ground_friction": 0.8, "dashpot_damping": 60.0},
                                            robot=args.robot, seed=args.seed, out_dir=args.out)
    m = results["metrics"]
    print(f"sponge ({len(sponge.particles)} particles, {len(sponge.springs)} springs): success={results['success']} "
          f"centroid {m['centroid_distance'] * 100:.1f} cm from the goal, fastest particle "
          f"{m['max_speed'] * 100:.1f} cm/s (failure class: {results['failure_class']}); privileged "
          f"{results['privileged']}; run folder {folder}")
    return results


if __name__ == "__main__":
    main()
