"""One GPU session for the tiled path: ceilings, parity, a variant sweep, the Newton comparison and
the PhysTwin-MPC planning budget, all in one process (one device call).

    python benchmarks/gpu_tiled.py --device cuda:0 --out DIR
    python benchmarks/gpu_tiled.py --device cpu --out /tmp/x --quick      # smoke run here

Writes DIR/gpu_tiled.json (ceilings, parity errors, sweep), DIR/sim_throughput_<dev>.json
(``benchmarks/sim_throughput.py`` with the warp modes graph and tiled and Newton's
SolverSemiImplicit, same process) and DIR/mpc_rope_<dev>.json (``benchmarks/mpc_rope.py
--budget phystwin``, tiled as the warp backend's CUDA default). ``--profile B`` instead runs one
tiled frame of B ropes (for ``ncu -k regex:simulate_frame_tiled``). Without open3d the spring
builder uses ``kdtree_open3d`` (same springs).
"""

from __future__ import annotations

import argparse
import datetime
import importlib.util
import json
import os
import sys
import time

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, HERE)
sys.path.insert(0, os.path.join(HERE, "..", "tests"))

import kdtree_open3d  # noqa: E402

SHIM = kdtree_open3d.install()

import warp as wp  # noqa: E402

# options of the "tiled" mode (block_dim, row_width, min_blocks_per_sm, split); {}: the defaults
VARIANTS = {"default": {}, "w6": {"row_width": 6}, "lb3": {"min_blocks_per_sm": 3},
            "bd224": {"block_dim": 224}, "bd512": {"block_dim": 512}, "split2": {"split": 2}}


def _load(name: str):
    spec = importlib.util.spec_from_file_location(name, os.path.join(HERE, f"{name}.py"))
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def ceilings(device: str) -> dict:
    """Measured device-to-device copy bandwidth [B/s] (read + write) and fp32 FMA rate [FLOP/s]."""
    n = 1 << 28
    a = wp.full(n, 1.0, dtype=float, device=device)
    b = wp.empty(n, dtype=float, device=device)
    times = []
    for _ in range(6):
        t0 = time.perf_counter()
        wp.copy(b, a)
        wp.synchronize_device(device)
        times.append(time.perf_counter() - t0)
    bw = 2 * 4 * n / float(np.median(times[1:]))
    del a, b
    threads = 132 * 2048 * 4
    out = wp.zeros(threads, dtype=float, device=device)
    iters = 16384
    wp.launch(_fma_chains, dim=threads, inputs=[iters, out], device=device)
    wp.synchronize_device(device)
    t0 = time.perf_counter()
    wp.launch(_fma_chains, dim=threads, inputs=[iters, out], device=device)
    wp.synchronize_device(device)
    flops = 2 * 8 * iters * threads / (time.perf_counter() - t0)
    return {"copy_bytes_per_s": bw, "fp32_flops_per_s": flops}


@wp.kernel(enable_backward=False)
def _fma_chains(iters: int, out: wp.array(dtype=float)):
    i = wp.tid()
    x0 = float(i) * 1e-9
    x1, x2, x3, x4, x5, x6, x7 = x0 + 1.0, x0 + 2.0, x0 + 3.0, x0 + 4.0, x0 + 5.0, x0 + 6.0, x0 + 7.0
    for _ in range(iters):
        x0 = x0 * 0.999 + 0.001
        x1 = x1 * 0.999 + 0.001
        x2 = x2 * 0.999 + 0.001
        x3 = x3 * 0.999 + 0.001
        x4 = x4 * 0.999 + 0.001
        x5 = x5 * 0.999 + 0.001
        x6 = x6 * 0.999 + 0.001
        x7 = x7 * 0.999 + 0.001
    out[i] = x0 + x1 + x2 + x3 + x4 + x5 + x6 + x7


def parity(device: str, seeds=(0, 3), graph: bool = True) -> list[dict]:
    """Tiled variants and graph on ``device`` against the float64 NumPy reference (every effect)."""
    from sim_helpers import every_effect_params, random_spring_system, reference_run

    from physflow.sim import Solver

    rows = []
    for seed in seeds:
        b, qd0 = random_spring_system(seed, controllers=2)
        model = b.finalize(device, world_count=3, params=every_effect_params(particle_collision=False))
        cqd = np.random.default_rng(seed).normal(0.0, 0.3, size=(3, 2, 3))
        ref = None
        for name, opts in [("graph", {"mode": "graph"})] * graph + [(k, {"mode": "tiled", **v})
                                                                    for k, v in VARIANTS.items() if "block_dim" not in v]:
            state, control = model.state(), model.control()
            state.set_velocities(qd0)
            control.set_controller_velocity(cqd)
            Solver(model, **opts).simulate(state, control, frames=1, substeps=101)
            if ref is None:
                ref = reference_run(model, np.tile(model.rest_positions, (3, 1)), np.tile(qd0, (3, 1)), cqd,
                                    control, 101)
            q, qd = state.particle_q.numpy(), state.particle_qd.numpy()
            err_q = float(np.linalg.norm(q - ref[0]) / np.linalg.norm(ref[0]))
            err_qd = float(np.linalg.norm(qd - ref[1]) / np.linalg.norm(ref[1]))
            rows.append({"seed": seed, "variant": name, "rel_err_q": err_q, "rel_err_qd": err_qd,
                         "pass": err_q <= 1e-5 and err_qd <= 1e-4})
            print(f"parity seed {seed} {name:8s}: q {err_q:.2e} qd {err_qd:.2e} {'ok' if rows[-1]['pass'] else 'FAIL'}",
                  flush=True)
    return rows


def sweep(device: str, batches: list[int], st, rounds: int, min_seconds: float) -> list[dict]:
    """Seconds per frame of each tiled variant on the reference rope (sim_throughput's setup)."""
    from physflow.sim import Solver

    rows = []
    for batch in batches:
        model = st.rope_model(device, batch)
        runners = {}
        for name, opts in VARIANTS.items():
            try:  # a variant that cannot build or launch here is reported, not fatal
                solver = Solver(model, mode="tiled", check_every=0, **opts)
                state, control = model.state(), model.control()
                solver.simulate(state, control, frames=1)
                wp.synchronize_device(device)
            except Exception as exc:  # noqa: BLE001
                print(f"sweep batch {batch} {name}: FAILED {exc!r}", flush=True)
                rows.append({"variant": name, "options": opts, "batch": batch, "error": repr(exc)})
                continue
            runners[name] = (lambda s=solver, x=state, c=control: s.simulate(x, c, frames=1))
        seconds = st.time_interleaved(runners, rounds, min_seconds)
        for name, sec in seconds.items():
            rate = batch * model.particle_count * st.SUBSTEPS / sec
            rows.append({"variant": name, "options": VARIANTS[name], "batch": batch, "seconds_per_frame": sec,
                         "particle_substeps_per_s": rate})
            print(f"sweep batch {batch:5d} {name:8s}: {rate / 1e9:7.2f} G particle-substeps/s ({sec * 1e3:8.3f} ms/frame)",
                  flush=True)
    return rows


def profile(device: str, batch: int) -> None:
    st = _load("sim_throughput")
    from physflow.sim import Solver

    model = st.rope_model(device, batch)
    solver = Solver(model, mode="tiled", check_every=0)
    state, control = model.state(), model.control()
    solver.simulate(state, control, frames=1)
    wp.synchronize_device(device)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--device", default="cuda:0")
    ap.add_argument("--out", required=True)
    ap.add_argument("--quick", action="store_true", help="small sizes (a CPU smoke run)")
    ap.add_argument("--profile", type=int, default=0, help="only run one tiled frame of this many ropes")
    ap.add_argument("--variants", default=",".join(VARIANTS), help="tiled variants to sweep (names of VARIANTS)")
    ap.add_argument("--minimal", action="store_true",
                    help="parity of the default variant, tiled vs Newton graph at 1 and 1,024 ropes, the budget")
    args = ap.parse_args(argv)
    wp.config.log_level = wp.LOG_WARNING
    wp.init()
    for name in [v for v in list(VARIANTS) if v not in args.variants.split(",")]:
        del VARIANTS[name]
    if args.profile:
        profile(args.device, args.profile)
        return 0
    os.makedirs(args.out, exist_ok=True)
    tag = args.device.replace(":", "")
    st = _load("sim_throughput")
    result = {"date": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
              "command": " ".join(["gpu_tiled.py"] + (argv if argv is not None else sys.argv[1:])),
              "card": st.card_name(args.device), "warp": wp.__version__, "open3d_standin": SHIM}
    dev = wp.get_device(args.device)
    if dev.is_cuda:
        result["sm_count"] = dev.sm_count
        result["max_shared_memory_per_block"] = dev.max_shared_memory_per_block
    print(f"card: {result['card']}", flush=True)
    batches = [1, 4] if args.quick else [1, 100, 1024]
    out_json = os.path.join(args.out, "gpu_tiled.json")
    if args.minimal:
        for name in [v for v in VARIANTS if v != "default"]:
            del VARIANTS[name]
    for key, fn in [("ceilings", lambda: None if args.minimal or not dev.is_cuda else ceilings(args.device)),
                    ("parity", lambda: parity(args.device, seeds=(3,) if args.minimal else (0, 3),
                                                     graph=not args.minimal))]:
        result[key] = _guarded(key, fn)
        _write(out_json, result)
    print(f"ceilings: {result['ceilings']}", flush=True)

    # the official comparison first (Newton in the same process), then the planning budget
    st.PHYSFLOW_MODES["warp"] = ["graph", "tiled"]
    st_json = os.path.join(args.out, f"sim_throughput_{tag}.json")
    _guarded("sim_throughput", lambda: st.main(
        ["--device", args.device, "--backends", "warp,newton", "--batch", "1,4" if args.quick else "1,100,1024",
         "--frames", "2" if args.quick else "3", "--min-seconds", "0" if args.quick else "1.0", "--json", st_json])
        if not args.minimal else _compare(args.device, st, st_json, result["command"], (1, 4) if args.quick else (1, 1024)))

    from physflow.sim.backends import warp as backend_warp

    backend_warp.CUDA_DEFAULT_MODE = "tiled"
    mpc_args = ["--budget", "phystwin", "--device", args.device, "--json", os.path.join(args.out, f"mpc_rope_{tag}.json")]
    if args.quick:
        mpc_args += ["--samples", "4", "--iterations", "1", "--frames", "4"]
    _guarded("mpc_rope", lambda: _load("mpc_rope").main(mpc_args))

    if args.minimal:
        return 0
    result["sweep"] = _guarded("sweep", lambda: sweep(args.device, batches, st, 2 if args.quick else 3,
                                                      0.0 if args.quick else 0.5))
    _write(out_json, result)
    return 0


def _compare(device: str, st, path: str, command: str, batches=(1, 1024)) -> None:
    """sim_throughput's records for warp "tiled" and Newton "graph" only (default: 1 and 1,024 ropes)."""
    records = []
    for batch in batches:
        model = st.rope_model(device, batch)
        runners = {("warp", "tiled"): st.physflow_frame("warp", "tiled", model),
                   ("newton", "graph"): st.newton_frame("graph", model)}
        for (name, mode), sec in st.time_interleaved(runners, 3, 0.3).items():
            rate = batch * model.particle_count * st.SUBSTEPS / sec
            records.append({"backend": name, "mode": mode, "device": device, "card": st.card_name(device),
                            "batch": batch, "particles": model.particle_count, "springs": model.spring_count,
                            "substeps_per_frame": st.SUBSTEPS, "seconds_per_frame": sec,
                            "particle_substeps_per_s": rate})
            print(f"{name:8s} {mode:6s} batch {batch:5d}: {rate / 1e9:7.3f} G particle-substeps/s "
                  f"({sec * 1e3:.3f} ms/frame)", flush=True)
    _write(path, {"date": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
                  "command": command, "warp": wp.__version__, "records": records})


def _guarded(name: str, fn):
    """Run one section; a failure is printed and recorded, and the later sections still run."""
    import traceback

    try:
        return fn()
    except Exception as exc:  # noqa: BLE001 - one device call must report every section it can
        traceback.print_exc()
        print(f"section {name} FAILED: {exc!r}", flush=True)
        return {"error": repr(exc)}


def _write(path: str, obj) -> None:
    tmp = path + ".tmp"
    with open(tmp, "w") as f:
        json.dump(obj, f, indent=2)
    os.replace(tmp, path)


if __name__ == "__main__":
    sys.exit(main())
