"""StraightenRope on the hidden rope plant in the issue's three settings, from ``physflow eval`` folders.

(a) the MPC reads the plant's true particles (``oracle.rope_particles: true``); (b) perceived state
and the twin identified on probes (``deformable.twin: identified``); (c) perceived state and the
default twin. Each folder is one ``physflow eval`` output; this collects its trials (``summary.json``)
and each run's metrics and twin record (``results.json``) into one JSON and prints the README row.

    python benchmarks/rope_twin_table.py --json benchmarks/results/eval_rope_twin_summary.json \\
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
    return {"trials": trials, "success": sum(bool(t["success"]) for t in trials), "count": len(trials),
            "seeds": sorted(t["seed"] for t in trials), "outcomes": classes,
            "end_to_end_mean_m": float(np.mean([t["metrics"]["end_to_end"] for t in done])) if done else None,
            "max_deviation_mean_m": float(np.mean([t["metrics"]["max_deviation"] for t in done])) if done else None,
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
            raise SystemExit(f"rope_twin_table: {item!r} is not NAME=FOLDER with FOLDER/summary.json")
        out["settings"][name] = collect(Path(folder))
    Path(args.json).write_text(json.dumps(out, indent=1))
    for name, s in out["settings"].items():
        print(f"| ({name}) | {s['success']}/{s['count']} | {s['end_to_end_mean_m']:.3f} | "
              f"{100 * s['max_deviation_mean_m']:.1f} | {s['outcomes']} | {s['seconds_mean']:.0f} |")


if __name__ == "__main__":
    main()
