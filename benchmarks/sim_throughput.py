"""Spring-mass throughput on the PhysTwin reference rope, physflow backends against Newton.

    python benchmarks/sim_throughput.py --device cpu --backends warp,newton --batch 1,16 --json out.json

Frames of all (backend, mode) pairs are timed round-robin in one process, so the ratios are
side by side. One record per (backend, mode, batch): particle-substeps per second of the reference rope (432
particles, ~6,100 springs, dt 5e-5, 666 substeps per frame). "newton" is Newton's own
SolverSemiImplicit on the same springs (ke = Y/L, kd = dashpot). For the comparison drag and the
ground are off in both (Newton has neither in this form); gravity is on in both. Every other
name is a physflow backend (``Solver(model, backend=name)``), tried in each of its modes;
"physflow-newton" is physflow's "newton" backend (Newton's solver plus physflow's drag and ground).
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
import subprocess
import sys
import time

import numpy as np
import warp as wp

from machine import card_name

SUBSTEPS = 666
PHYSFLOW_MODES = {"warp": ["fused", "graph", "eager", "tiled"], "warp-gather": ["eager", "graph"],
                  "taichi": ["lanes", "lanes16", "gather", "ranges"],
                  "physflow-newton": ["semi_implicit"]}
# Benchmark names that differ from the Solver's backend names ("newton" here is Newton's own baseline).
PHYSFLOW_BACKENDS = {"physflow-newton": "newton"}
MODE_OPTION = {"physflow-newton": "solver"}  # the backend option a mode sets (default "mode")
# benchmark modes that are a backend mode with options: one chunk of 16 lanes runs on one thread
MODE_VARIANTS = {("taichi", "lanes16"): {"mode": "lanes", "lanes": 16}}


def rope_model(device: str, batch: int):
    from physflow.sim import SimParams, reference_rope

    params = SimParams(dt=5e-5, substeps=SUBSTEPS, drag_damping=0.0, ground_height=-10.0)
    return reference_rope(height=0.5).finalize(device, world_count=batch, params=params)


def physflow_frame(name: str, mode: str | None, model):
    """A callable advancing a fresh state of ``model`` by one frame with a physflow backend."""
    from physflow.sim import Solver

    options = {} if mode is None else {MODE_OPTION.get(name, "mode"): mode}
    options = MODE_VARIANTS.get((name, mode), options)
    solver = Solver(model, backend=PHYSFLOW_BACKENDS.get(name, name), check_every=0, **options)
    state, control = model.state(), model.control()
    frame = lambda: solver.simulate(state, control, frames=1)
    frame.solver = solver
    return frame


def newton_frame(mode: str, model):
    """A callable advancing Newton's SolverSemiImplicit on the same springs by one frame."""
    import newton

    from physflow.sim.backends.newton_convert import to_newton_model

    nm = to_newton_model(model)
    solver = newton.solvers.SolverSemiImplicit(nm)
    s0, s1, control = nm.state(), nm.state(), nm.control()
    dt = model.params.dt

    def frame():
        nonlocal s0, s1
        for _ in range(SUBSTEPS):
            s0.clear_forces()
            solver.step(s0, s1, control, None, dt)
            s0, s1 = s1, s0  # SUBSTEPS is even: the captured graph ends where it began

    if mode == "eager":
        return frame
    frame()  # load modules before capture
    with wp.ScopedCapture(device=model.device) as cap:
        frame()
    return lambda: wp.capture_launch(cap.graph)


def time_interleaved(runners: dict, rounds: int, min_seconds: float, cores: dict | None = None) -> dict:
    """Median seconds per frame of each runner, timed round-robin so load noise hits all alike.

    ``cores``, if given, receives per runner the median of the process's CPU time over the wall
    time of a frame: the cores it got (other processes, and the scheduler's fair share per
    session, can hold a multi-threaded mode to fewer cores than it has threads).
    """
    for fn in runners.values():  # warm-up: compilation, graph capture, caches
        fn()
    wp.synchronize()
    times = {k: [] for k in runners}
    used = {k: [] for k in runners}
    start = time.perf_counter()
    r = 0
    while r < rounds or (time.perf_counter() - start < min_seconds and r < 20 * rounds):
        for key, fn in runners.items():
            t0, c0 = time.perf_counter(), time.process_time()
            fn()
            wp.synchronize()
            times[key].append(time.perf_counter() - t0)
            used[key].append((time.process_time() - c0) / times[key][-1])
        r += 1
    if cores is not None:
        cores.update({k: float(np.median(v)) for k, v in used.items()})
    return {k: float(np.median(v)) for k, v in times.items()}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--backends", default="warp,newton")
    ap.add_argument("--batch", default="1,16")
    ap.add_argument("--frames", type=int, default=5, help="timed rounds (at least)")
    ap.add_argument("--min-seconds", type=float, default=2.0)
    ap.add_argument("--json", required=True, help="output file")
    args = ap.parse_args(argv)
    wp.config.log_level = wp.LOG_WARNING  # no greeting or per-module load lines
    wp.init()
    load_start = _load_average()
    records = []
    for batch in [int(b) for b in args.batch.split(",")]:
        model = rope_model(args.device, batch)
        runners = {}
        for name in args.backends.split(","):
            for mode in (["graph", "eager"] if name == "newton" else PHYSFLOW_MODES.get(name, [None])):
                if (name, mode) in MODE_VARIANTS and batch < MODE_VARIANTS[(name, mode)].get("lanes", 0):
                    continue  # a chunk wider than the batch is padding
                runners[(name, mode)] = (newton_frame(mode, model) if name == "newton"
                                         else physflow_frame(name, mode, model))
        load, cores = _load_average(), {}
        seconds = time_interleaved(runners, args.frames, args.min_seconds, cores)
        for (name, mode), sec in seconds.items():
            rate = batch * model.particle_count * SUBSTEPS / sec
            records.append({"backend": name, "mode": mode, "device": args.device, "card": card_name(args.device),
                            "batch": batch, "particles": model.particle_count, "springs": model.spring_count,
                            "substeps_per_frame": SUBSTEPS, "seconds_per_frame": sec,
                            "particle_substeps_per_s": rate, "cores_used": cores[(name, mode)],
                            "load_average_start": load,
                            **_detail(runners[(name, mode)])})
            print(f"{name:12s} {str(mode):7s} batch {batch:5d}: {rate / 1e6:9.2f} M particle-substeps/s "
                  f"({sec * 1e3:.2f} ms/frame, {cores[(name, mode)]:.2f} cores)", flush=True)
    best = {}
    for r in records:
        key = (r["backend"], r["batch"])
        best[key] = max(best.get(key, 0.0), r["particle_substeps_per_s"])
    ratios = []
    for (name, batch), rate in sorted(best.items()):
        if name != "newton" and ("newton", batch) in best:
            ratios.append({"backend": name, "batch": batch, "ratio_vs_newton_best": rate / best[("newton", batch)]})
            print(f"{name} / newton (best modes) at batch {batch}: {rate / best[('newton', batch)]:.2f}x")
    out = {"date": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
           "command": " ".join([os.path.basename(sys.argv[0])] + (argv if argv is not None else sys.argv[1:])),
           "git": _git_rev(), "warp": wp.__version__, "machine": card_name(args.device), "cpu_count": os.cpu_count(),
           # 1, 5 and 15 min load averages: other processes on the machine share its cores
           "load_average_start": load_start, "load_average_end": _load_average(),
           "records": records, "ratios": ratios}
    tmp = args.json + ".tmp"
    with open(tmp, "w") as f:
        json.dump(out, f, indent=2)
    os.replace(tmp, args.json)
    return 0


def _detail(frame) -> dict:
    """What a mode chose at run time: the lanes of taichi "lanes", the threads of taichi "ranges"."""
    backend = getattr(getattr(frame, "solver", None), "backend", None)
    if getattr(backend, "mode", None) == "lanes":
        return {"lanes": backend._lanes}
    if getattr(backend, "mode", None) == "ranges":
        r = backend._ranges
        return {"threads": r.threads, "threads_last_used": r.active,
                "seconds_per_substep_by_threads": {str(k): v for k, v in r.seconds.items()}}
    return {}


def _load_average() -> list[float]:
    try:
        return [round(x, 2) for x in os.getloadavg()]
    except OSError:
        return []


def _git_rev() -> str:
    try:
        return subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True,
                              cwd=os.path.dirname(os.path.abspath(__file__))).stdout.strip()
    except OSError:
        return ""


if __name__ == "__main__":
    sys.exit(main())
