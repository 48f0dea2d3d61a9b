"""Evaluation scaling: N real trials serial vs on Ray with --workers 2, and Ray's overhead per trial.

    python benchmarks/eval_scaling.py --json out.json [--trials 4] [--workers 2]
        [--config tasks/configs/place_cup_panda.yaml] [--set KEY=VALUE ...] [--overhead-trials 40]

Sections of the JSON:

- ``real``: the same N trials (the config made cheap with ``--set``, defaults in ``CHEAP``: the
  whole pipeline, one flow candidate, a small camera, no video) run by ``evaluate`` serially and
  on a local Ray instance with ``--workers``; wall seconds of each (Ray's start counted apart),
  the speed-up, each trial's seconds, and how far the run folders are the same byte for byte
  (the files that differ, and in results.json the keys: only timed ones should).
- ``overhead``: the seconds each trial adds beyond its own work, serial and on Ray, from a runner
  that sleeps ``sleep_s`` and writes a 64 kB folder: the wall of M trials minus that of one per
  worker, per trial and worker, less the sleep (fixed costs such as Ray's start cancel out).
- ``throughput``: trials per hour and per core-hour measured here, and the core-hours a
  1,000-trial sweep of this config takes at that rate.
- ``machine``: CPU, cores, load average (1, 5, 15 min) at start and end: on a shared machine the
  other work's load bounds the speed-up, and the JSON says how busy it was.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from machine import cpu_name  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
CHEAP = ("flow.candidates=1", "flow.implausible=[]", "flow.frame_count=21", "flow.fps=8.0", "flow.track_grid=16",
         "camera.width=240", "camera.height=180", "rigid.settle_steps=4", "execution.video=false")


class SleepRunner:
    """A ``run_task`` stand-in that sleeps and writes results.json and a 64 kB file (pickled by value)."""

    def __init__(self, sleep_s: float) -> None:
        self.sleep_s = sleep_s

    def __call__(self, cfg, *, out_dir, show_progress=False):
        import json as _json
        import os as _os
        import time as _time
        from pathlib import Path as _Path

        _time.sleep(self.sleep_s)
        final = _Path(out_dir)
        tmp = final.parent / f".{final.name}.partial-{_os.getpid()}"
        tmp.mkdir(parents=True)
        (tmp / "blob.bin").write_bytes(_os.urandom(64 * 1024))
        results = {"task": cfg.task, "robot": cfg.robot, "seed": cfg.seed, "success": True, "failure_class": None,
                   "seconds": {"total": self.sleep_s}, "config": _json.loads(cfg.model_dump_json())}
        (tmp / "results.json").write_text(_json.dumps(results))
        _os.rename(tmp, final)
        return results, final


def _compare_runs(a: Path, b: Path) -> dict:
    """Files the same byte for byte in two evaluations' runs/, and those that differ."""
    same, differ = 0, []
    files = sorted(p.relative_to(a) for p in a.rglob("*") if p.is_file())
    for rel in files:
        other = b / rel
        if other.is_file() and other.read_bytes() == (a / rel).read_bytes():
            same += 1
        else:
            differ.append(rel.as_posix())
    missing = sorted(p.relative_to(b).as_posix() for p in b.rglob("*") if p.is_file() and not (a / p.relative_to(b)).is_file())
    return {"files": len(files), "same_bytes": same, "differ": differ, "only_in_ray": missing}


def _results_differences(a: Path, b: Path) -> dict:
    """{top-level key: trials whose results.json differ there} between two evaluations' runs/
    (``seconds`` is timed; so is the rigid executor's ``message``, which gives its planning time)."""
    keys: dict[str, int] = {}
    for path in sorted(a.rglob("results.json")):
        x, y = (json.loads(p.read_text()) for p in (path, b / path.relative_to(a)))
        for k in sorted(set(x) | set(y)):
            if x.get(k) != y.get(k):
                keys[k] = keys.get(k, 0) + 1
    return keys


def _ray_init(workers: int) -> float:
    import ray

    t0 = time.perf_counter()
    ray.init(num_cpus=workers, num_gpus=0, include_dashboard=False, object_store_memory=512 * 1024 * 1024,
             log_to_driver=False, configure_logging=True, logging_level="warning")
    return time.perf_counter() - t0


def real_section(cfg, trials: int, workers: int, work: Path) -> dict:
    import ray

    from physflow.run.eval_ray import RaySettings
    from physflow.run.evaluate import evaluate

    t0 = time.perf_counter()
    serial = evaluate([cfg], trials=trials, out_dir=work / "serial", show_progress=False)
    serial_s = time.perf_counter() - t0
    start_s = _ray_init(workers)
    t0 = time.perf_counter()
    try:
        parallel = evaluate([cfg], trials=trials, out_dir=work / "ray", show_progress=False,
                            parallel=RaySettings(workers=workers))
    finally:
        ray_s = time.perf_counter() - t0
        ray.shutdown()
    summary_same = (work / "serial" / "summary.json").read_bytes() == (work / "ray" / "summary.json").read_bytes()
    untimed = [{k: v for k, v in t.items() if k != "seconds"} for t in serial.trials]
    return {
        "trials": trials, "workers": workers,
        "serial_wall_s": round(serial_s, 2), "ray_start_s": round(start_s, 2), "ray_trials_wall_s": round(ray_s, 2),
        "speedup_trials": round(serial_s / ray_s, 3), "speedup_with_ray_start": round(serial_s / (ray_s + start_s), 3),
        "serial_trial_total_s": [t["seconds"].get("total") for t in serial.trials],
        "ray_trial_total_s": [t["seconds"].get("total") for t in parallel.trials],
        "success_serial": [t["success"] for t in serial.trials], "success_ray": [t["success"] for t in parallel.trials],
        "summary_entries_same_untimed": untimed == [{k: v for k, v in t.items() if k != "seconds"}
                                                    for t in parallel.trials],
        "summary_json_same_bytes": summary_same,
        "results_json_keys_differing": _results_differences(work / "serial" / "runs", work / "ray" / "runs"),
        "run_files": _compare_runs(work / "serial" / "runs", work / "ray" / "runs"),
    }


def overhead_section(cfg, trials: int, workers: int, sleep_s: float, work: Path) -> dict:
    """Seconds each trial adds beyond its own work: from the walls of ``trials`` and of a few
    trials (the difference cancels fixed costs: the summary, Ray's worker start), serial and on
    Ray; each is warmed by a first evaluation that is not counted."""
    import ray

    from physflow.run.eval_ray import RaySettings
    from physflow.run.evaluate import evaluate

    runner = SleepRunner(sleep_s)

    def wall(n: int, name: str, parallel=None) -> float:
        t0 = time.perf_counter()
        evaluate([cfg], trials=n, out_dir=work / name, show_progress=False, runner=runner, parallel=parallel)
        return time.perf_counter() - t0

    wall(1, "o_swarm")  # imports and the first plot, not counted
    serial_few, serial_many = wall(1, "o_s1"), wall(trials, "o_sn")
    start_s = _ray_init(workers)
    try:
        settings = RaySettings(workers=workers)
        wall(workers, "o_warm", settings)
        ray_few, ray_many = wall(workers, "o_r1", settings), wall(trials, "o_rn", settings)
    finally:
        ray.shutdown()
    rounds = (trials - workers) / workers  # trials each worker runs beyond the first
    return {"trials": trials, "workers": workers, "sleep_s": sleep_s, "ray_start_s": round(start_s, 2),
            "serial_wall_s": {"1": round(serial_few, 2), str(trials): round(serial_many, 2)},
            "ray_wall_s": {str(workers): round(ray_few, 2), str(trials): round(ray_many, 2)},
            "serial_overhead_per_trial_s": round((serial_many - serial_few) / (trials - 1) - sleep_s, 4),
            "ray_overhead_per_trial_s": round((ray_many - ray_few) / rounds - sleep_s, 4)}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--json", required=True)
    ap.add_argument("--config", default=str(ROOT / "tasks/configs/place_cup_panda.yaml"))
    ap.add_argument("--set", action="append", default=None, help=f"KEY=VALUE overrides (default: {' '.join(CHEAP)})")
    ap.add_argument("--trials", type=int, default=4)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--overhead-trials", type=int, default=40)
    ap.add_argument("--sleep", type=float, default=0.25, help="seconds per trial of the overhead runner")
    ap.add_argument("--skip-real", action="store_true")
    args = ap.parse_args()

    import ray

    from physflow.run.config import load_config
    from physflow.run.eval_sweep import apply_assignment, parse_sets

    overrides = tuple((k, v[0]) for k, v in parse_sets(args.set if args.set is not None else CHEAP))
    cfg = apply_assignment(load_config(args.config), overrides)
    record = {"benchmark": "eval_scaling", "python": platform.python_version(), "ray": ray.__version__,
              "machine": {"cpu": cpu_name(), "cores": os.cpu_count(), "load_start": [round(x, 2) for x in os.getloadavg()]},
              "config": {"file": Path(args.config).name, "overrides": dict(overrides)}}
    with tempfile.TemporaryDirectory(prefix="eval_scaling_") as tmp:
        work = Path(tmp)
        record["overhead"] = overhead_section(cfg, args.overhead_trials, args.workers, args.sleep, work)
        if not args.skip_real:
            real = real_section(cfg, args.trials, args.workers, work)
            record["real"] = real
            per_trial = real["serial_wall_s"] / real["trials"]
            per_hour = 3600 * real["trials"] / (real["ray_trials_wall_s"] + real["ray_start_s"])
            record["throughput"] = {
                "serial_s_per_trial": round(per_trial, 2),
                "trials_per_hour_serial": round(3600 / per_trial, 1),
                "trials_per_hour_ray": round(per_hour, 1),
                "trials_per_core_hour": round(per_hour / args.workers, 1),
                "core_hours_for_1000_trials": round(1000 / (per_hour / args.workers), 1),
            }
    record["machine"]["load_end"] = [round(x, 2) for x in os.getloadavg()]
    Path(args.json).parent.mkdir(parents=True, exist_ok=True)
    Path(args.json).write_text(json.dumps(record, indent=2) + "\n")
    print(json.dumps(record, indent=2))


if __name__ == "__main__":
    main()
