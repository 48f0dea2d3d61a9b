"""The evaluation with perceived inputs beside the same with every oracle on (NovaFlow's ablation).

    python benchmarks/eval_ablation.py --out out/ablation [--trials 10] [--first-seed 100]
        [--workers 2] [--modes perceived oracle] [--results benchmarks/results] [--prefix eval_]
        CONFIG [CONFIG ...]

Per mode, each config is written again with its ``oracle:`` section filled in and evaluated by
``physflow eval`` into ``OUT/<mode>``:
- ``perceived``: every switch with a perceived replacement on this task and robot is off
  (``physflow.run.oracle.unreplaced`` says which have none; those stay on and the run's
  ``privileged`` lists them);
- ``oracle``: every switch on.
The summaries (``physflow eval``'s ``summary.json`` and ``summary.md``) are copied to
``RESULTS/<prefix><mode>_summary.json`` / ``.md``; ``RESULTS/<prefix><mode>_run.json`` names the
machine, the command, the exit code, the wall time and the load average (``--prefix``: ``eval_``).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path


def oracle_section(cfg, mode: str) -> dict:
    """{switch: on} of ``cfg`` (a TaskConfig) for ``mode``."""
    from physflow.run.oracle import TRUTHS, unreplaced

    if mode == "oracle":
        return dict.fromkeys(TRUTHS, True)
    section = {}
    for name in TRUTHS:
        trial = cfg.model_copy(update={"oracle": cfg.oracle.model_copy(update={name: False})})
        section[name] = name in unreplaced(trial)
    return section


def write_configs(configs: list[Path], mode: str, folder: Path) -> list[Path]:
    """The configs with their ``oracle:`` sections for ``mode``, written into ``folder``."""
    import yaml

    from physflow.run.config import load_config

    folder.mkdir(parents=True, exist_ok=True)
    out = []
    for path in configs:
        cfg = load_config(path)
        data = yaml.safe_load(path.read_text())
        data["oracle"] = oracle_section(cfg, mode)
        target = folder / path.name
        target.write_text(f"# {path.name} with the oracle switches of the '{mode}' ablation\n"
                          + yaml.safe_dump(data, sort_keys=False))
        out.append(target)
    return out


def main(argv=None) -> int:
    from machine import cpu_name

    from physflow.cli import main as physflow

    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("configs", nargs="+", type=Path)
    parser.add_argument("--out", type=Path, required=True, help="evaluation folder (one subfolder per mode)")
    parser.add_argument("--trials", type=int, default=10)
    parser.add_argument("--first-seed", type=int, default=100)
    parser.add_argument("--workers", type=int, default=1)
    parser.add_argument("--modes", nargs="+", default=["perceived", "oracle"], choices=["perceived", "oracle"])
    parser.add_argument("--results", type=Path, default=Path("benchmarks/results"))
    parser.add_argument("--prefix", default="eval_", help="of the result files' names")
    args = parser.parse_args(argv)
    worst = 0
    for mode in args.modes:
        configs = write_configs(args.configs, mode, args.out / f"{mode}_configs")
        load_start, t0 = os.getloadavg(), time.time()
        code = physflow(["eval", *map(str, configs), "--trials", str(args.trials), "--first-seed",
                         str(args.first_seed), "--workers", str(args.workers), "--out", str(args.out / mode),
                         "--no-progress"])
        worst = max(worst, code)
        args.results.mkdir(parents=True, exist_ok=True)
        for name in ("summary.json", "summary.md"):  # the physflow eval files, as they are
            text = (args.out / mode / name).read_text()
            (args.results / f"{args.prefix}{mode}_{name}").write_text(text)
        run = {"mode": mode, "machine": cpu_name(), "command": " ".join(sys.argv), "exit_code": code,
               "load_average_start": load_start, "load_average_end": os.getloadavg(), "wall_s": time.time() - t0}
        (args.results / f"{args.prefix}{mode}_run.json").write_text(json.dumps(run, indent=1) + "\n")
    return worst


if __name__ == "__main__":
    sys.exit(main())
