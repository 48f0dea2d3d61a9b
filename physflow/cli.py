"""The ``physflow`` command."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from physflow.robots import ROBOT_UIDS


def _demo(args) -> int:
    import warp as wp

    wp.config.log_level = wp.LOG_WARNING  # no greeting or per-module load lines
    from physflow.run.demo import main as demo

    out = Path(args.out)
    blocked = next((p for p in (out, *out.parents) if p.exists() and not p.is_dir()), None)
    if blocked is not None:
        return _user_error("demo output error", f"{out}: cannot be a folder: {blocked} is a file")
    s = demo(out_dir=args.out, frames=args.frames, device=args.device)
    print(f"rope: {s['particles']} particles, {s['springs']} springs; {s['frames']} frames at {s['fps']:.0f} fps "
          f"simulated in {s['sim_seconds']:.1f} s")
    print(f"dragged {s['rope_displacement_m']:.3f} m; lowest particle at z = {s['min_height_m'] * 1e3:.1f} mm")
    print(f"wrote {s['picture']}\nwrote {s['video']}")
    return 0


def _quiet_libraries() -> None:
    import logging
    import warnings

    import warp as wp

    wp.config.log_level = wp.LOG_WARNING
    warnings.filterwarnings("ignore")
    logging.getLogger("mani_skill").setLevel(logging.ERROR)


def _config_error(err) -> int:
    return _user_error("config error", err)


def _user_error(what: str, err) -> int:
    """A mistake the user can fix: one line (or one per key) on stderr, exit code 2."""
    print(f"physflow: {what}:\n{err}", file=sys.stderr)
    return 2


def _run(args) -> int:
    from physflow.run.config import ConfigError, load_config
    from physflow.run.folders import RunFolderError, check_run_folder

    out = None if args.out is None else Path(args.out).absolute()  # absolute, not resolved: a link stays a link
    try:
        cfg = load_config(args.config).with_overrides(
            robot=args.robot, seed=args.seed, output_dir=None if out is None else out.parent)
    except ConfigError as err:
        return _config_error(err)
    from physflow.run.runner import run_folder

    try:
        check_run_folder(Path(args.out) if args.out is not None else run_folder(cfg), force=args.force)
    except RunFolderError as err:
        return _user_error("run folder error", err)
    _quiet_libraries()
    from physflow.run.outputs import summary_table
    from physflow.run.runner import run_task

    try:
        results, folder = run_task(cfg, out_dir=out, show_progress=not args.no_progress, force=args.force)
    except RunFolderError as err:  # the folder changed while the run was going
        return _user_error("run folder error", err)
    print(summary_table(results))
    print(f"wrote {folder}")
    return 0


def _eval_error(message: str) -> int:
    print(f"physflow eval: error: {message}", file=sys.stderr)
    return 2


def _eval_parallel(args):
    """The ``RaySettings`` of --workers / --ray-address (None: serial, and Ray is not imported)."""
    if args.workers is not None and args.workers < 1:
        raise ValueError(f"--workers must be >= 1, got {args.workers}")
    if args.cpus_per_trial <= 0 or args.gpus_per_trial < 0:
        raise ValueError(f"--cpus-per-trial must be > 0 and --gpus-per-trial >= 0, got "
                         f"{args.cpus_per_trial:g} and {args.gpus_per_trial:g}")
    if args.ray_address is not None and not args.ray_address.strip():
        raise ValueError("--ray-address is empty (use auto or HOST:PORT)")
    if args.ray_address is None and (args.workers or 1) == 1:
        return None
    from physflow.run.eval_ray import RaySettings

    return RaySettings(workers=args.workers, address=args.ray_address, cpus_per_trial=args.cpus_per_trial,
                       gpus_per_trial=args.gpus_per_trial)


def _eval(args) -> int:
    from physflow.run.config import ConfigError, load_config
    from physflow.run.eval_sweep import SweepError, parse_sets
    from physflow.run.eval_trials import EvalInputError, plan_trials

    try:
        sweep = parse_sets(args.set)
        if args.robot is not None and "robot" in (k for k, _ in sweep):
            raise SweepError("--set robot: conflicts with --robot; give one of them")
        configs = [load_config(p) for p in args.configs]
        if args.robot is not None:
            configs = [c.with_overrides(robot=args.robot) for c in configs]
        plan_trials(configs, trials=args.trials, first_seed=args.first_seed, out_dir=Path(args.out), sweep=sweep)
        parallel = _eval_parallel(args)
    except ConfigError as err:
        return _config_error(err)
    except (SweepError, EvalInputError, ValueError) as err:
        return _eval_error(str(err))
    out = Path(args.out)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        return _eval_error(f"--out {out}: cannot be made a folder ({err.strerror or err})")
    _quiet_libraries()
    from physflow.run.evaluate import evaluate

    try:
        report = evaluate(configs, trials=args.trials, out_dir=out, first_seed=args.first_seed, sweep=sweep,
                          parallel=parallel, show_progress=not args.no_progress)
    except EvalInputError as err:
        return _eval_error(str(err))
    except ConnectionError as err:  # Ray's, for an address where no cluster answers
        if parallel is None:
            raise
        return _eval_error(f"--ray-address {args.ray_address}: {err}")
    except KeyboardInterrupt:
        print(f"physflow eval: interrupted; the finished trials are in {out / 'runs'}, rerun to resume",
              file=sys.stderr)
        return 130
    print(report.text)
    print(f"wrote {report.folder}")
    if report.errors:
        print(f"physflow eval: {report.errors} of {len(report.trials)} trials crashed (failure class error; "
              "see summary.json)", file=sys.stderr)
        return 1
    return 0


def _add_view(sub) -> None:
    """``view`` comes from the viewer package; without it the command explains what is missing."""
    try:
        from physflow.viz.cli_view import add_view_parser
    except ImportError as err:
        view = sub.add_parser("view", help="interactive 3D viewer of a run (unavailable: see its message)")
        view.add_argument("path")
        message = f"the viewer is not available ({err}); reinstall physflow with its viz dependencies"
        view.set_defaults(func=lambda args: (print(f"physflow view: error: {message}", file=sys.stderr), 2)[1])
        return
    add_view_parser(sub)


def build_parser() -> argparse.ArgumentParser:
    from physflow import __version__

    ap = argparse.ArgumentParser(prog="physflow", description="Physics-centred manipulation from 3D object flow.")
    ap.add_argument("--version", action="version", version=f"physflow {__version__}")
    sub = ap.add_subparsers(dest="command", required=True)
    demo = sub.add_parser("demo", help="simulate the reference rope dragged across a table; write a picture and a video")
    demo.add_argument("--out", default="out/demo", help="output folder (default: out/demo)")
    demo.add_argument("--frames", type=int, default=60, help="frames at 30 fps (default: 60)")
    demo.add_argument("--device", default="cpu", help='"cpu" or "cuda:N"')
    demo.set_defaults(func=_demo)

    run = sub.add_parser("run", help="run one task config end to end: observe, flow, plan, execute, evaluate")
    run.add_argument("config", help="task config YAML (e.g. tasks/configs/straighten_rope_panda.yaml)")
    run.add_argument("--robot", choices=ROBOT_UIDS, default=None, help="override the config's robot")
    run.add_argument("--seed", type=int, default=None, help="override the config's seed")
    run.add_argument("--out", default=None, help="run folder (default: <output_dir>/<task>_<robot>_seed<S>); "
                     "physflow writes only a new or empty folder, or replaces its own earlier run with --force")
    run.add_argument("--force", action="store_true", help="replace an earlier physflow run in the run folder")
    run.add_argument("--no-progress", action="store_true", help="no progress bars")
    run.set_defaults(func=_run)

    ev = sub.add_parser("eval", help="seeded repeated runs of task configs; success, runtime, failure tables")
    ev.add_argument("configs", nargs="+", help="task config YAML files")
    ev.add_argument("--trials", type=int, default=10, help="seeds per config (default: 10)")
    ev.add_argument("--first-seed", type=int, default=0, help="seed of the first trial (default: 0)")
    ev.add_argument("--robot", choices=ROBOT_UIDS, default=None, help="override every config's robot")
    ev.add_argument("--out", default="out/eval", help="evaluation folder; rerunning skips finished trials")
    ev.add_argument("--set", action="append", default=[], metavar="KEY=V1,V2,...",
                    help="sweep a config key (dotted, e.g. flow.candidates=1,3); repeatable: the grid of all values")
    ev.add_argument("--workers", type=int, default=None,
                    help="trials at once on a local Ray instance started here (default: 1, serial, no Ray)")
    ev.add_argument("--ray-address", default=None, metavar="ADDR",
                    help="run the trials on a running Ray cluster (auto or HOST:PORT)")
    ev.add_argument("--cpus-per-trial", type=float, default=1.0, help="CPUs each Ray task declares (default: 1)")
    ev.add_argument("--gpus-per-trial", type=float, default=0.0, help="GPUs each Ray task declares (default: 0)")
    ev.add_argument("--no-progress", action="store_true", help="no progress bar (the per-trial lines remain)")
    ev.set_defaults(func=_eval)

    _add_view(sub)
    return ap


def main(argv=None) -> int:
    """Exit codes: 0 done, 2 a user error (named on stderr, nothing written), 130 interrupted."""
    args = build_parser().parse_args(argv)
    try:
        return args.func(args)
    except KeyboardInterrupt:
        print("physflow: interrupted (a run folder appears only once its run completes)", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
