"""``physflow eval``: seeded repeated runs of task configs and their tables.

Trial ``s`` of a config is ``run_task`` with ``seed = first_seed + s``, written to
``OUT/runs/<task>_<robot>_seed<seed>/``. A trial whose run folder holds ``results.json`` is
finished and is read instead of rerun, so an interrupted evaluation resumes where it stopped
(run folders are complete or absent, see ``physflow.run.runner``). A trial that crashes is
reported as ``error`` with its message and retried on the next invocation.

Outputs in OUT: ``summary.md`` (success-rate table per task x robot, NovaFlow Fig. 5;
per-module runtime table; failure-class counts), ``summary.json`` (every trial's outcome) and
``failures.png`` (success and failure classes per task x robot, stacked).
"""

from __future__ import annotations

import json
import traceback
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from physflow.run.outputs import format_table
from physflow.plan.types import FAILURE_CLASSES

MODULES = ("setup", "observe", "flow_video", "flow_depth", "flow_calibrate", "flow_track", "flow_ground",
           "flow_select", "execute", "total")


@dataclass
class EvalReport:
    """trials: one dict per trial (task, robot, seed, success, failure_class, seconds, skipped)."""

    trials: list
    text: str
    folder: Path


def trial_folder(out_dir: Path, cfg, seed: int) -> Path:
    return Path(out_dir) / "runs" / f"{cfg.name}_seed{seed}"


def _outcome(results: dict, skipped: bool) -> dict:
    return dict(task=results["task"], robot=results["robot"], seed=results["seed"], success=bool(results["success"]),
                failure_class=results.get("failure_class"), seconds=results.get("seconds", {}), skipped=skipped)


def evaluate(configs, *, trials: int, out_dir: Path, first_seed: int = 0, show_progress: bool = True,
             runner=None) -> EvalReport:
    """Run (or read back) ``trials`` seeds of every config; write and return the tables.

    runner: ``run_task``-compatible callable (default ``physflow.run.runner.run_task``).
    """
    from tqdm import tqdm

    if trials < 1:
        raise ValueError(f"evaluate: trials must be >= 1, got {trials}")
    if runner is None:
        from physflow.run.runner import run_task as runner
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    jobs = [(cfg, first_seed + k) for cfg in configs for k in range(trials)]
    outcomes = []
    bar = tqdm(jobs, desc="trials", disable=not show_progress, dynamic_ncols=True)
    for cfg, seed in bar:
        folder = trial_folder(out_dir, cfg, seed)
        bar.set_postfix_str(f"{cfg.name} seed {seed}")
        done = folder / "results.json"
        if done.is_file():
            outcomes.append(_outcome(json.loads(done.read_text()), skipped=True))
            continue
        try:
            results, _ = runner(cfg.with_overrides(seed=seed), out_dir=folder, show_progress=False)
            outcomes.append(_outcome(results, skipped=False))
        except KeyboardInterrupt:
            raise
        except Exception as err:  # a crash is a result of the evaluation too; retried on rerun
            outcomes.append(dict(task=cfg.task, robot=cfg.robot, seed=seed, success=False, failure_class="error",
                                 seconds={}, skipped=False, error=f"{type(err).__name__}: {err}",
                                 traceback=traceback.format_exc(limit=4)))
    text = tables(outcomes)
    (out_dir / "summary.md").write_text(text + "\n")
    (out_dir / "summary.json").write_text(json.dumps(outcomes, indent=2) + "\n")
    plot_failures(outcomes, out_dir / "failures.png")
    return EvalReport(outcomes, text, out_dir)


def _short(task: str) -> str:
    return task.removeprefix("Physflow").removesuffix("-v1")


def tables(outcomes: list) -> str:
    """The three Markdown tables: success per task x robot, runtime per module, failure classes."""
    tasks = sorted({o["task"] for o in outcomes})
    robots = sorted({o["robot"] for o in outcomes})
    rows = []
    for t in tasks:
        row = [_short(t)]
        for r in robots:
            sel = [o for o in outcomes if o["task"] == t and o["robot"] == r]
            ok = sum(o["success"] for o in sel)
            row.append(f"{ok}/{len(sel)} ({100 * ok / len(sel):.0f} %)" if sel else "-")
        rows.append(row)
    success = format_table(["task"] + robots, rows)
    groups = sorted({(o["task"], o["robot"]) for o in outcomes})
    timed = [o for o in outcomes if o["seconds"]]
    runtime_rows = []
    for m in MODULES:
        row = [m]
        for g in groups:
            vals = [o["seconds"].get(m) for o in timed if (o["task"], o["robot"]) == g and m in o["seconds"]]
            row.append(f"{np.mean(vals):.1f}" if vals else "-")
        runtime_rows.append(row)
    runtime = format_table(["module [s]"] + [f"{_short(t)} {r}" for t, r in groups], runtime_rows)
    classes = FAILURE_CLASSES + ("error",)
    fail_rows = []
    for t, r in groups:
        sel = [o for o in outcomes if (o["task"], o["robot"]) == (t, r)]
        fail_rows.append([_short(t), r, len(sel), sum(o["success"] for o in sel)]
                         + [sum(o["failure_class"] == c for o in sel) for c in classes])
    failures = format_table(["task", "robot", "trials", "success"] + list(classes), fail_rows)
    n_skip = sum(o["skipped"] for o in outcomes)
    return (f"### Success rate ({len(outcomes)} trials, {n_skip} read back from earlier runs)\n\n{success}\n\n"
            f"### Mean runtime per module (seconds per trial)\n\n{runtime}\n\n### Failure classes\n\n{failures}")


def plot_failures(outcomes: list, path: Path) -> Path:
    """Stacked bars per task x robot: success, then each failure class (counts)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    groups = sorted({(o["task"], o["robot"]) for o in outcomes})
    labels = ["success"] + list(FAILURE_CLASSES) + ["error"]
    counts = np.zeros((len(labels), len(groups)))
    for j, g in enumerate(groups):
        for o in outcomes:
            if (o["task"], o["robot"]) == g:
                counts[0 if o["success"] else labels.index(o["failure_class"]), j] += 1
    fig, ax = plt.subplots(figsize=(max(5, 0.9 * len(groups) + 2), 3.6), dpi=110)
    bottom = np.zeros(len(groups))
    colours = ["#4caf50", "#9c27b0", "#2196f3", "#ff9800", "#f44336", "#777777"]
    for i, label in enumerate(labels):
        ax.bar(range(len(groups)), counts[i], bottom=bottom, label=label, color=colours[i])
        bottom += counts[i]
    ax.set_xticks(range(len(groups)), [f"{_short(t)}\n{r}" for t, r in groups], fontsize=7)
    ax.set_ylabel("trials (success, then failure classes)")
    ax.legend(fontsize=7, ncol=6, loc="lower center", bbox_to_anchor=(0.5, 1.08), frameon=False)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
    return path
