"""The perceived rope's estimate over a whole perceived run, replayed with other twins.

Per seed: one perceived RopeToShape run (every oracle switch off, the volumetric plant) records
what each of its rope estimates took in (the control step, the gripper's pose and command, the
three sensors' clouds) and, for scoring only, the plant's true centreline. The recording is then
replayed through ``PerceivedRope`` with each twin below, the robot's motion as recorded, and
each estimate scored against the truth: its mean distance off the true curve (the shape, which
the sensors see) and point-wise (which also counts the estimate sliding along itself).

Twins: ``yield``, the run path's (``rope_sensing.ROPE_TWIN_VALUES``), and ``elastic``,
PhysTwin's springs without a yield (``TWIN_VALUES``); ``--yield-strain``/``--plastic-time``
add one more.

    python benchmarks/rope_estimate_replay.py --json benchmarks/results/rope_estimate_replay_cpu.json --seeds 0 1 2 3
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time

import numpy as np

ORACLE_OFF = ("grounding", "robot_hidden", "video_robot_hidden", "sensor_depth", "video_depth", "video_goal",
              "selector_goal", "obstacles", "table_height", "object_at_rest", "handle_pose", "rope_particles")


class _Recorder:
    """Wraps ``PerceivedRope`` so that every estimate's inputs and the truth are kept."""

    def __init__(self):
        from physflow.run import rope_sensing as rs

        self.rs, self.log = rs, {"calls": []}
        self._saved = (rs.PerceivedRope.__init__, rs.PerceivedRope._clouds, rs.PerceivedRope.update)
        self._own = {name: rs.PerceivedRope.__dict__.get(name) for name in ("__init__", "_clouds", "update")}

    def __enter__(self):
        rs, log = self.rs, self.log
        init, clouds, update = self._saved

        def record_init(rope, env, *, table_height, seed=0, **estimator):
            log["config"] = dict(table=table_height, seed=seed, estimator=estimator, rope_config=env.rope_config,
                                 control_freq=env.control_freq, step=int(np.asarray(env.elapsed_steps).reshape(-1)[0]),
                                 grip=np.array(env.grip_matrix()))
            init(rope, env, table_height=table_height, seed=seed, **estimator)
            log["first_clouds"] = log.pop("seen")

        def record_clouds(rope, grip):
            log["seen"] = [np.array(c) for c in clouds(rope, grip)]
            return log["seen"]

        def record_update(rope, closed):
            now, grip = rope._clock(), np.array(rope.env.grip_matrix())
            log.pop("seen", None)
            update(rope, closed)
            log["calls"].append(dict(now=now, closed=bool(closed), grip=grip, clouds=log.pop("seen", None),
                                     truth=np.array(rope.env.rope_positions())))

        rs.PerceivedRope.__init__, rs.PerceivedRope._clouds, rs.PerceivedRope.update = (
            record_init, record_clouds, record_update)
        return self

    def __exit__(self, *_):
        for name, own in self._own.items():  # what the class had of its own (update is inherited)
            if own is None:
                delattr(self.rs.PerceivedRope, name)
            else:
                setattr(self.rs.PerceivedRope, name, own)


def record_run(robot: str, seed: int) -> tuple[dict, dict]:
    """(recording, the run's results.json) of one perceived RopeToShape run."""
    from pathlib import Path

    from physflow.run.config import load_config
    from physflow.run.eval_sweep import apply_assignment
    from physflow.run.runner import run_task

    here = Path(__file__).resolve().parent
    cfg = load_config(here.parent / "tasks" / "configs" / f"rope_to_shape_{robot}.yaml")
    cfg = apply_assignment(cfg, [("seed", seed), ("deformable.plant", "volumetric"),
                                 *((f"oracle.{k}", False) for k in ORACLE_OFF), ("execution.video", False)])
    with tempfile.TemporaryDirectory() as out, _Recorder() as rec:
        results, _ = run_task(cfg, out_dir=Path(out) / "run", show_progress=False)
    return rec.log, results


class _ReplayEnv:
    """What ``PerceivedRope`` reads of the env, from a recording."""

    def __init__(self, log):
        c = log["config"]
        self.rope_config, self.control_freq = c["rope_config"], c["control_freq"]
        self.elapsed_steps, self.grip, self.queued = c["step"], c["grip"], log["first_clouds"]

    def grip_matrix(self):
        return self.grip

    def rope_clouds(self, sensors, rng=None, occluders=()):
        return self.queued


def _dense(curve: np.ndarray, count: int = 2000) -> np.ndarray:
    s = np.r_[0.0, np.cumsum(np.linalg.norm(np.diff(curve, axis=0), axis=1))]
    t = np.linspace(0.0, s[-1], count)
    return np.stack([np.interp(t, s, curve[:, k]) for k in range(3)], 1)


def replay(log: dict, values: dict) -> dict:
    """Scores [cm] of the recording's estimates made again with a twin of ``values``."""
    from scipy.spatial import cKDTree

    from physflow.run import rope_sensing as rs

    saved, rs.ROPE_TWIN_VALUES = rs.ROPE_TWIN_VALUES, values
    try:
        env, c = _ReplayEnv(log), log["config"]
        rope = rs.PerceivedRope(env, table_height=c["table"], seed=c["seed"], **c["estimator"])
        flip = None
        shape, point = [], []
        for call in log["calls"]:
            env.elapsed_steps, env.grip = call["now"], call["grip"]
            if call["clouds"] is not None:
                env.queued = call["clouds"]
            rope.update(call["closed"])
            estimate, truth = rope.centreline(), call["truth"]
            if flip is None:  # the sensors cannot tell the ends apart: match them once, at the first look
                flip = np.linalg.norm(estimate - truth[::-1], axis=1).mean() < np.linalg.norm(estimate - truth, axis=1).mean()
            truth = truth[::-1] if flip else truth
            shape.append(cKDTree(_dense(truth)).query(estimate)[0].mean())
            point.append(np.linalg.norm(estimate - truth, axis=1).mean())
    except Exception as err:  # a twin that diverges is a result too
        return {"failed": f"{type(err).__name__}: {err}"[:200]}
    finally:
        rs.ROPE_TWIN_VALUES = saved
    shape, point = 100 * np.array(shape), 100 * np.array(point)
    return {"shape_mean_cm": float(shape.mean()), "shape_worst_cm": float(shape.max()),
            "shape_final_cm": float(shape[-1]), "point_mean_cm": float(point.mean()), "estimates": len(shape)}


def main() -> None:
    sys.path.insert(0, os.path.dirname(__file__))
    from machine import cpu_name

    import physflow.tasks.envs  # noqa: F401  (registers the envs)
    from physflow.run import rope_sensing as rs

    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--json", required=True, help="output file")
    p.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2, 3])
    p.add_argument("--robot", default="panda", choices=["panda", "spot"])
    p.add_argument("--yield-strain", type=float, help="one more twin: this yield strain ...")
    p.add_argument("--plastic-time", type=float, help="... and this plastic time [s]")
    args = p.parse_args()
    twins = {"yield": dict(rs.ROPE_TWIN_VALUES), "elastic": dict(rs.TWIN_VALUES)}
    if args.yield_strain is not None:
        twins["extra"] = {**rs.TWIN_VALUES, "yield_strain": args.yield_strain,
                          "plastic_time": args.plastic_time or rs.ROPE_YIELD["plastic_time"]}
    rows = []
    for seed in args.seeds:
        t0 = time.perf_counter()
        log, results = record_run(args.robot, seed)
        row = {"seed": seed, "run_success": bool(results["success"]), "run_seconds": time.perf_counter() - t0,
               **{name: replay(log, values) for name, values in twins.items()}}
        rows.append(row)
        print(json.dumps(row), flush=True)
    summary = {name: {k: [min(r[name][k] for r in rows if k in r[name]), max(r[name][k] for r in rows if k in r[name])]
                      for k in ("shape_mean_cm", "shape_worst_cm", "point_mean_cm")} for name in twins}
    out = {"machine": cpu_name(), "load_average": os.getloadavg(), "robot": args.robot, "seeds": args.seeds,
           "twins": {k: {n: v[n] for n in ("yield_strain", "plastic_time") if n in v} for k, v in twins.items()},
           "summary_min_max": summary, "rows": rows}
    with open(args.json, "w") as f:
        json.dump(out, f, indent=1)
    print(json.dumps(summary, indent=1))


if __name__ == "__main__":
    main()
