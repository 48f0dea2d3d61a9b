"""The rope's twin in the loop: identification on probes, open-loop prediction, state estimation.

Per seed, on the hidden volumetric plant of the rope task (``rope_plant="volumetric"``): the
run path's ``identify_on_probes`` (a training probe and a held-out probe by the robot, stage 1
on the training probe's sensed clouds) records the identified stiffness and friction against
the plant's draws per unit mass (a different lattice and spring topology than the twin's, so
the stiffness is an effective one: the prediction errors are the measure), and both twins'
open-loop prediction of the held-out probe against the plant's true centreline over 1 s and
3 s. Then a third motion (``CHECK_PROBE``) is tracked by the state estimator, once with the
identified twin and once (the episode replayed) with the default twin: the estimate's error
against the true centreline. The truths are read only for scoring.

    python benchmarks/twin_loop.py --json benchmarks/results/twin_loop_cpu.json --seeds 100 101 102
"""

from __future__ import annotations

import argparse
import json
import os
import time

import numpy as np

# lift 3 cm while drawing the end 6 cm out along the rope, hold, lower: unlike either probe
CHECK_PROBE = ((0.0, (0.0, 0.0, 0.0)), (0.8, (0.06, 0.0, 0.03)), (1.2, (0.06, 0.0, 0.03)),
               (1.6, (0.06, 0.0, 0.004)), (1.8, (0.06, 0.0, 0.004)))


def _episode(robot: str, seed: int):
    import gymnasium as gym

    import physflow.tasks.envs  # noqa: F401  (registers the envs)
    from physflow.run.plants import ManiSkillRopePlant
    from physflow.run.rope_sensing import PerceivedRope

    env = gym.make("PhysflowStraightenRope-v1", robot_uids=robot, obs_mode="state", control_mode="pd_ee_delta_pose",
                   rope_plant="volumetric")
    env.reset(seed=seed)
    u = env.unwrapped
    table = u.task_spec().table_height  # as the run path's table_height (the estimator's floor)
    rope = PerceivedRope(u, table_height=table, seed=seed)
    return env, rope, ManiSkillRopePlant(env, perceived=rope, table_height=table)


def _estimate_error(plant, rope, end: int) -> dict:
    """Mean and max [mm] of the estimated centreline's distance to the plant's over ``CHECK_PROBE``."""
    from physflow.run.rope_probe import run_probe

    u = plant.u
    try:
        record = run_probe(plant, rope, CHECK_PROBE, end=end, witness=u.rope_positions)
    except RuntimeError as err:  # the twin holds nothing where the gripper closed: the estimate is off
        return {"failed": str(err)}
    from physflow.run.rope_identify import centreline_distances

    d = centreline_distances(record.estimates, rope.weights, record.truth)
    return {"mean_mm": float(1e3 * d.mean()), "max_mm": float(1e3 * d.max()),
            "final_mean_mm": float(1e3 * d[-1].mean())}


def one_seed(robot: str, seed: int) -> dict:
    from physflow.run.rope_identify import identify_on_probes, per_unit_mass

    t0 = time.perf_counter()
    env, rope, plant = _episode(robot, seed)
    u = env.unwrapped
    record = identify_on_probes(plant, rope, seed=seed, witness=u.rope_positions)
    if "failed" in record:  # the probes missed the rope: nothing identified
        env.close()
        return {**record, "seconds": time.perf_counter() - t0}
    hidden = per_unit_mass(u.hidden_plant())
    fitted = record["identified"]["values"]
    record["hidden_per_unit_mass"] = hidden
    record["relative_error"] = {k: fitted[k] / hidden[k] - 1.0 for k in fitted}
    rope.adopt(fitted)  # the identified twin tracked, whichever the held-out check adopted
    record["estimate_identified"] = _estimate_error(plant, rope, record["probe_end"])
    env.close()
    env, rope, plant = _episode(robot, seed)  # the same episode, the default twin
    record["estimate_default"] = _estimate_error(plant, rope, record["probe_end"])
    env.close()
    record["seconds"] = time.perf_counter() - t0
    return record


def main() -> None:
    import sys

    sys.path.insert(0, os.path.dirname(__file__))
    from machine import cpu_name

    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--json", required=True, help="output file")
    p.add_argument("--seeds", type=int, nargs="+", default=[100, 101, 102])
    p.add_argument("--robot", default="panda", choices=["panda", "spot_arm"])
    args = p.parse_args()
    rows, all_rows = [], []
    for seed in args.seeds:
        all_rows.append({"seed": seed, **one_seed(args.robot, seed)})
        if "failed" in all_rows[-1]:
            print(json.dumps({k: all_rows[-1][k] for k in ("seed", "failed")}), flush=True)
            continue
        rows.append(all_rows[-1])
        print(json.dumps({k: rows[-1][k] for k in ("seed", "relative_error", "heldout_error_mm_default",
                                                   "heldout_error_mm_identified", "estimate_default",
                                                   "estimate_identified")}), flush=True)
    if not rows:
        raise SystemExit("twin_loop: no seed's probes held the rope")

    def stat(key, horizon, k):
        return float(np.mean([r[key][horizon][k] for r in rows]))

    summary = {f"heldout_{h}_{name}_mean_max_mm": [stat(f"heldout_error_mm_{name}", h, 0), stat(f"heldout_error_mm_{name}", h, 1)]
               for name in ("default", "identified") for h in ("1s", "3s")}
    for name in ("default", "identified"):
        done = [r[f"estimate_{name}"] for r in rows if "failed" not in r[f"estimate_{name}"]]
        summary[f"estimate_{name}_failed"] = len(rows) - len(done)
        summary[f"estimate_{name}_mean_mm"] = float(np.mean([e["mean_mm"] for e in done])) if done else None
        summary[f"estimate_{name}_max_mm"] = float(np.max([e["max_mm"] for e in done])) if done else None
    summary["identified_adopted"] = sum(r["adopted"] == "identified" for r in rows)
    summary["probes_missed"] = len(all_rows) - len(rows)
    summary["median_abs_relative_error"] = {k: float(np.median([abs(r["relative_error"][k]) for r in rows]))
                                            for k in rows[0]["relative_error"]}
    out = {"machine": cpu_name(), "load_average": os.getloadavg(), "robot": args.robot, "seeds": args.seeds,
           "summary": summary, "rows": all_rows}
    with open(args.json, "w") as f:
        json.dump(out, f, indent=1)
    print(json.dumps(summary, indent=1))


if __name__ == "__main__":
    main()
