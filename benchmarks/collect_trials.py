"""Collect run folders' results.json into one JSON of trials (the ``physflow eval`` summary's
per-trial fields plus the config's oracle section, ``privileged`` and the task metrics).

    python benchmarks/collect_trials.py --json out.json RUN_FOLDER [RUN_FOLDER ...]
"""

from __future__ import annotations

import argparse
import json
import os
from pathlib import Path


def trial(folder: Path) -> dict:
    r = json.loads((folder / "results.json").read_text())
    cfg = r.get("config", {})
    return dict(task=r["task"], robot=r["robot"], seed=r["seed"], success=bool(r["success"]),
                failure_class=r.get("failure_class"), privileged=r.get("privileged"),
                oracle=cfg.get("oracle"), calibration=cfg.get("flow", {}).get("calibration"),
                metrics=r.get("metrics", {}), seconds_total=r.get("seconds", {}).get("total"), run=folder.name)


def main(argv=None) -> None:
    from machine import cpu_name

    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--json", type=Path, required=True)
    parser.add_argument("folders", nargs="+", type=Path)
    args = parser.parse_args(argv)
    trials = [trial(f) for f in args.folders]
    out = {"machine": cpu_name(), "load_average": os.getloadavg(), "trials": trials,
           "success": f"{sum(t['success'] for t in trials)}/{len(trials)}"}
    args.json.write_text(json.dumps(out, indent=2) + "\n")


if __name__ == "__main__":
    main()
