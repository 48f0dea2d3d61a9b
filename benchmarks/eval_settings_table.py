"""One task's evaluations in several named settings, from ``physflow eval`` folders, into one JSON.

Each folder is one ``physflow eval`` output; this collects its trials (``summary.json``) and each
run's metrics, ``privileged`` list and twin record (``results.json``), the mean of every numeric
metric per setting, and prints a README row per setting. StraightenRope's three settings on the
hidden plant: (a) the MPC reads the plant's true particles (``oracle.rope_particles: true``), (b)
perceived state and the twin identified on probes (``deformable.twin: identified``), (c) perceived
state and the default twin::

    python benchmarks/eval_settings_table.py --json benchmarks/results/eval_rope_twin_summary.json \\
        a=out/twin_a b=out/twin_b c=out/twin_c
"""

from __future__ import annotations

import argparse
import json
import os
from pathlib import Path

import numpy as np


def collect(folder: Path) -> dict:
    """The eval folder's trials with each run's metrics, and their totals."""
    trials = json.loads((folder / "summary.json").read_text())
    for t in trials:
        results = folder / t["folder"] / "results.json"
        if results.is_file():
            r = json.loads(results.read_text())
            t["metrics"] = r.get("metrics")
            t["privileged"] = r.get("privileged")
            if "twin" in r:
                t["twin"] = {k: r["twin"][k] for k in ("adopted", "failed", "identified") if k in r["twin"]}
    done = [t for t in trials if t.get("metrics")]
    classes: dict = {}
    for t in trials:
        key = "success" if t["success"] else (t.get("failure_class") or "error")
        classes[key] = classes.get(key, 0) + 1
    numeric = sorted({k for t in done for k, v in t["metrics"].items() if isinstance(v, float)})
    return {"trials": trials, "success": sum(bool(t["success"]) for t in trials), "count": len(trials),
            "seeds": sorted(t["seed"] for t in trials), "outcomes": classes,
            "metric_means": {k: float(np.mean([t["metrics"][k] for t in done if k in t["metrics"]])) for k in numeric},
            "seconds_mean": float(np.mean([t["seconds"]["total"] for t in trials if t.get("seconds")]))}


def main() -> None:
    import sys

    sys.path.insert(0, os.path.dirname(__file__))
    from machine import cpu_name

    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--json", required=True, help="output file")
    p.add_argument("settings", nargs="+", metavar="NAME=FOLDER", help="a physflow eval output folder per setting")
    args = p.parse_args()
    out = {"machine": cpu_name(), "load_average": os.getloadavg(), "settings": {}}
    for item in args.settings:
        name, sep, folder = item.partition("=")
        if not sep or not (Path(folder) / "summary.json").is_file():
            raise SystemExit(f"eval_settings_table: {item!r} is not NAME=FOLDER with FOLDER/summary.json")
        out["settings"][name] = collect(Path(folder))
    Path(args.json).write_text(json.dumps(out, indent=1))
    for name, s in out["settings"].items():
        means = " | ".join(f"{k} {v:.4f}" for k, v in s["metric_means"].items())
        print(f"| ({name}) | {s['success']}/{s['count']} | {means} | {s['outcomes']} | {s['seconds_mean']:.0f} |")


if __name__ == "__main__":
    main()
