"""The tables and plot of an evaluation, from its trial outcomes (``summary.json``'s entries).

``summary.md``: success rate per task x robot (NovaFlow Fig. 5), mean runtime per module,
failure-class counts, and one success table per swept key (its values x task/robot).
Where two configs of one evaluation share a task x robot, their rows carry the config's name.
``failures.png``: success and failure classes per task x robot, stacked. All three files are
written atomically.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from physflow.files import write_figure_atomic, write_text_atomic
from physflow.plan.types import FAILURE_CLASSES
from physflow.run.outputs import format_table

MODULES = ("setup", "observe", "flow_video", "flow_depth", "flow_calibrate", "flow_track", "flow_ground",
           "flow_select", "execute", "total")
CLASSES = FAILURE_CLASSES + ("error",)


def _short(task: str) -> str:
    return task.removeprefix("Physflow").removesuffix("-v1")


def _keyed(outcomes: list) -> list[tuple[tuple, dict]]:
    """(group, outcome) pairs; a group is (task, robot, variant), the variant being the config's
    name where several configs of the evaluation share that task x robot, else ""."""
    names: dict[tuple, set] = {}
    for o in outcomes:
        names.setdefault((o["task"], o["robot"]), set()).add(o.get("config"))
    return [((o["task"], o["robot"], (o.get("config") or "") if len(names[o["task"], o["robot"]]) > 1 else ""), o)
            for o in outcomes]


def _group_label(task: str, robot: str, variant: str, sep: str = " ") -> str:
    return f"{_short(task)}{sep}{robot}" + (f" ({variant})" if variant else "")


def _rate(sel: list) -> str:
    ok = sum(o["success"] for o in sel)
    return f"{ok}/{len(sel)} ({100 * ok / len(sel):.0f} %)" if sel else "-"


def _by_group(keyed: list) -> dict[tuple, list]:
    out: dict[tuple, list] = {}
    for g, o in keyed:
        out.setdefault(g, []).append(o)
    return out


def _success_table(keyed: list) -> str:
    robots = sorted({g[1] for g, _ in keyed})
    by_group = _by_group(keyed)
    rows = []
    for task, variant in sorted({(g[0], g[2]) for g, _ in keyed}):
        rows.append([_short(task) + (f" ({variant})" if variant else "")]
                    + [_rate(by_group.get((task, r, variant), [])) for r in robots])
    return format_table(["task"] + robots, rows)


def _runtime_table(keyed: list, groups: list) -> str:
    by_group = _by_group(keyed)
    rows = []
    for m in MODULES:
        row = [m]
        for g in groups:
            vals = [o["seconds"][m] for o in by_group[g] if m in o["seconds"]]
            row.append(f"{np.mean(vals):.1f}" if vals else "-")
        rows.append(row)
    return format_table(["module [s]"] + [_group_label(*g) for g in groups], rows)


def _failure_table(keyed: list, groups: list) -> str:
    by_group = _by_group(keyed)
    rows = []
    for g in groups:
        sel = by_group[g]
        label = _short(g[0]) + (f" ({g[2]})" if g[2] else "")
        rows.append([label, g[1], len(sel), sum(o["success"] for o in sel)]
                    + [sum(o["failure_class"] == c for o in sel) for c in CLASSES])
    return format_table(["task", "robot", "trials", "success"] + list(CLASSES), rows)


def _value_text(value) -> str:
    return value if isinstance(value, str) else json.dumps(value)


def sweep_table(outcomes: list, key: str) -> str:
    """Success per value of the swept ``key`` (rows, in the order swept) and task x robot (columns)."""
    keyed = _keyed(outcomes)
    values = []
    for o in outcomes:
        if o["sweep"][key] not in values:
            values.append(o["sweep"][key])
    groups = sorted({g for g, _ in keyed})
    rows = [[_value_text(v)] + [_rate([o for h, o in keyed if h == g and o["sweep"][key] == v]) for g in groups]
            for v in values]
    return format_table([key] + [_group_label(*g) for g in groups], rows)


def tables(outcomes: list) -> str:
    """The Markdown of summary.md: success, runtime, failure classes, then one table per swept key."""
    keyed = _keyed(outcomes)
    groups = sorted({g for g, _ in keyed})
    swept = list(outcomes[0].get("sweep", {})) if outcomes else []
    n_skip = sum(o["skipped"] for o in outcomes)
    pooled = f"; pooled over {', '.join(swept)}" if swept else ""
    text = (f"### Success rate ({len(outcomes)} trials, {n_skip} read back from earlier runs{pooled})\n\n"
            f"{_success_table(keyed)}\n\n"
            f"### Mean runtime per module (seconds per trial)\n\n{_runtime_table(keyed, groups)}\n\n"
            f"### Failure classes\n\n{_failure_table(keyed, groups)}")
    for key in swept:
        text += f"\n\n### Success rate by {key}\n\n{sweep_table(outcomes, key)}"
    return text


def plot_failures(outcomes: list, path: Path) -> Path:
    """Stacked bars per task x robot: success, then each failure class (counts); written atomically."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    keyed = _keyed(outcomes)
    groups = sorted({g for g, _ in keyed})
    labels = ["success"] + list(CLASSES)
    counts = np.zeros((len(labels), len(groups)))
    for g, o in keyed:
        counts[0 if o["success"] else labels.index(o["failure_class"]), groups.index(g)] += 1
    fig, ax = plt.subplots(figsize=(max(5, 0.9 * len(groups) + 2), 3.6), dpi=110)
    bottom = np.zeros(len(groups))
    colours = ["#4caf50", "#9c27b0", "#2196f3", "#ff9800", "#f44336", "#777777"]
    for i, label in enumerate(labels):
        ax.bar(range(len(groups)), counts[i], bottom=bottom, label=label, color=colours[i])
        bottom += counts[i]
    ax.set_xticks(range(len(groups)), [_group_label(*g, sep="\n") for g in groups], fontsize=7)
    ax.set_ylabel("trials (success, then failure classes)")
    ax.legend(fontsize=7, ncol=6, loc="lower center", bbox_to_anchor=(0.5, 1.08), frameon=False)
    fig.tight_layout()
    return write_figure_atomic(path, fig)


def write_summary(out_dir: Path, outcomes: list) -> str:
    """Write summary.md, summary.json and failures.png into ``out_dir`` (each atomically); the text."""
    text = tables(outcomes)
    write_text_atomic(Path(out_dir) / "summary.md", text + "\n")
    write_text_atomic(Path(out_dir) / "summary.json", json.dumps(outcomes, indent=2) + "\n")
    plot_failures(outcomes, Path(out_dir) / "failures.png")
    return text
