"""The trials of an evaluation: their identity, run folders, finished results, and one trial run.

A trial is one config (after any ``--set`` sweep values) and one seed. Its identity is the
config's id: the first 8 hex digits of the SHA-256 of the validated config without ``seed`` and
``output_dir``, with the input files (``flow.file``, ``goal.keyframes``) taken by name and
content, so editing a config or its flow file gives new trials. The run folder is
``OUT/runs/<task>_<robot>_<id>_seed<seed>`` (e.g. ``PlaceCup_panda_3fa9c0e1_seed4``): two configs
of the same task x robot never share a folder. A folder is a finished trial only if its
``results.json`` reads back with the expected task, robot, seed and config; anything else is
rerun, with one line saying why.
"""

from __future__ import annotations

import hashlib
import json
import re
import traceback
from dataclasses import dataclass, field
from pathlib import Path

from physflow.plan.types import FAILURE_CLASSES
from physflow.run.eval_sweep import apply_assignment, sweep_grid

INPUT_FILES = (("goal", "keyframes"), ("flow", "file"))
BOOKKEEPING = ("seed", "output_dir")  # not part of a trial's config identity


class EvalInputError(ValueError):
    """An evaluation's request is invalid (trials, seeds, a repeated config); nothing was run."""


def config_identity(cfg) -> dict:
    """The JSON form of ``cfg`` that defines its trials (input files by name and SHA-256)."""
    data = json.loads(cfg.model_dump_json(exclude=set(BOOKKEEPING)))
    for section, key in INPUT_FILES:
        path = getattr(getattr(cfg, section), key)
        if path is not None:
            data[section][key] = {"name": Path(path).name,
                                  "sha256": hashlib.sha256(Path(path).read_bytes()).hexdigest()}
    return data


def config_id(cfg) -> str:
    """8 hex digits naming ``cfg``'s identity (see :func:`config_identity`)."""
    text = json.dumps(config_identity(cfg), sort_keys=True)
    return hashlib.sha256(text.encode()).hexdigest()[:8]


def trial_folder(out_dir: Path, cfg, seed: int) -> Path:
    """``OUT/runs/<task>_<robot>_<config id>_seed<seed>``."""
    return Path(out_dir) / "runs" / f"{cfg.name}_{config_id(cfg)}_seed{seed}"


@dataclass(frozen=True)
class Trial:
    """One config at one seed. cfg has the trial's seed; sweep: ((key, value), ...) applied to it."""

    cfg: object
    label: str
    config_id: str
    sweep: tuple
    folder: Path
    identity: dict = field(compare=False, repr=False)

    @property
    def seed(self) -> int:
        return self.cfg.seed

    def describe(self) -> str:
        """``PlaceCup_panda seed 3`` plus the swept values, for progress lines."""
        swept = "".join(f" {k}={_show(v)}" for k, v in self.sweep)
        return f"{self.cfg.name} seed {self.seed}{swept}"


def _show(value) -> str:
    return json.dumps(list(value) if isinstance(value, tuple) else value) if not isinstance(value, str) else value


def _labels(configs) -> list[str]:
    """A short name per config: its file's stem, the whole path where two stems collide."""
    stems = [c.source_file.stem if c.source_file is not None else c.name for c in configs]
    return [str(c.source_file) if stems.count(s) > 1 and c.source_file is not None else s
            for c, s in zip(configs, stems)]


def plan_trials(configs, *, trials: int, first_seed: int, out_dir: Path, sweep=()) -> list[Trial]:
    """Every trial: sweep values x configs x seeds, in that order (the last fastest).

    Raises ``EvalInputError`` for trials < 1, a negative seed, or two inputs that give the same
    config (they would share run folders and be counted twice); ``SweepError`` for a bad value.
    """
    if not configs:
        raise EvalInputError("no config to evaluate")
    if isinstance(trials, bool) or not isinstance(trials, int) or trials < 1:
        raise EvalInputError(f"--trials must be a whole number >= 1, got {trials}")
    if isinstance(first_seed, bool) or not isinstance(first_seed, int) or first_seed < 0:
        raise EvalInputError(f"--first-seed must be a whole number >= 0, got {first_seed}")
    labels = _labels(configs)
    seen: dict[str, tuple] = {}
    planned = []
    for assignment in sweep_grid(sweep):
        for cfg, label in zip(configs, labels):
            variant = apply_assignment(cfg, assignment) if assignment else cfg
            identity, cid = config_identity(variant), config_id(variant)
            where = label + "".join(f" {k}={_show(v)}" for k, v in assignment)
            if cid in seen:
                first, first_identity = seen[cid]
                why = "are the same config" if first_identity == identity else "have the same config id (a hash collision)"
                raise EvalInputError(f"{first} and {where} {why}; give it once")
            seen[cid] = (where, identity)
            for k in range(trials):
                seeded = variant.with_overrides(seed=first_seed + k)
                planned.append(Trial(seeded, label, cid, tuple(assignment),
                                     trial_folder(out_dir, variant, seeded.seed), identity))
    return planned


def _flat(data, prefix: str = "") -> dict:
    if not isinstance(data, dict):
        return {prefix: data}
    out = {}
    for k, v in data.items():
        out.update(_flat(v, f"{prefix}{k}."))
    return {k.rstrip("."): v for k, v in out.items()}


def config_differences(stored: dict, cfg) -> list[str]:
    """``["flow.candidates: 3 (stored) != 2", ...]``: where a results.json's config differs from
    ``cfg``, bookkeeping keys aside and input files by name (their content is in the folder's id)."""
    expected = _flat({k: v for k, v in json.loads(cfg.model_dump_json()).items() if k not in BOOKKEEPING})
    found = _flat({k: v for k, v in stored.items() if k not in BOOKKEEPING})
    for section, key in INPUT_FILES:
        for side in (expected, found):
            name = f"{section}.{key}"
            if isinstance(side.get(name), str):
                side[name] = Path(side[name]).name
    return [f"{k}: {found.get(k, '(missing)')!r} (stored) != {expected.get(k, '(missing)')!r}"
            for k in sorted(set(expected) | set(found)) if expected.get(k, "(missing)") != found.get(k, "(missing)")]


def _check_results(data, trial: Trial) -> str | None:
    """Why ``data`` (a parsed results.json) is not this trial's finished result, or None."""
    if not isinstance(data, dict):
        return f"holds a {type(data).__name__}, not a mapping"
    types = {"task": str, "robot": str, "seed": int, "success": bool, "seconds": dict, "config": dict}
    for key, kind in types.items():
        if not isinstance(data.get(key), kind) or (kind is int and isinstance(data.get(key), bool)):
            return f"{key} is missing or not a {kind.__name__}"
    if data.get("failure_class") not in FAILURE_CLASSES + (None,):
        return f"has an unknown failure_class {data.get('failure_class')!r}"
    if (data.get("failure_class") is None) != data["success"]:
        return f"has success {data['success']} with failure_class {data.get('failure_class')!r}"
    for key, want in (("task", trial.cfg.task), ("robot", trial.cfg.robot), ("seed", trial.seed)):
        if data[key] != want:
            return f"is of {key} {data[key]!r}, not {want!r}"
    diff = config_differences(data["config"], trial.cfg)
    if diff:
        return "is of another config (" + "; ".join(diff[:3]) + (f"; {len(diff) - 3} more" if len(diff) > 3 else "") + ")"
    return None


def read_finished(trial: Trial) -> tuple[dict | None, str | None]:
    """(outcome read back, None) for a finished trial; (None, why it runs again) for a folder that
    is not one; (None, None) where there is no folder."""
    path = trial.folder / "results.json"
    if not trial.folder.exists():
        return None, None
    shown = f"{trial.folder.parent.name}/{trial.folder.name}/results.json"
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        return None, f"{shown}: missing (an incomplete run folder); running {trial.describe()} again"
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as err:
        return None, f"{shown}: unreadable ({type(err).__name__}: {err}); running {trial.describe()} again"
    why = _check_results(data, trial)
    if why is not None:
        return None, f"{shown} {why}; running {trial.describe()} again"
    return outcome(trial, data, skipped=True), None


def sibling_note(trial: Trial, runs: list[Path], planned_ids: set[str]) -> str | None:
    """A line naming an earlier run of the same task x robot x seed under another config (one that
    this evaluation does not run), so a changed config is said, not silently left beside."""
    pattern = re.compile(rf"{re.escape(trial.cfg.name)}(?:_([0-9a-f]{{8}}))?_seed{trial.seed}")
    best = None
    for folder in runs:
        m = pattern.fullmatch(folder.name)
        if m is None or m.group(1) in planned_ids:
            continue
        try:
            stored = json.loads((folder / "results.json").read_text(encoding="utf-8"))["config"]
            diff = config_differences(stored, trial.cfg)
        except (OSError, ValueError, KeyError, TypeError, AttributeError):
            continue
        if best is None or len(diff) < len(best[1]):
            best = (folder, diff)
    if best is None:
        return None
    folder, diff = best
    if not diff and pattern.fullmatch(folder.name).group(1) is None:
        return (f"{trial.describe()}: runs/{folder.name} is of the layout without config ids; not read back, "
                f"running the trial into runs/{trial.folder.name}")
    what = "; ".join(diff[:3]) or "an input file's content"
    return f"{trial.describe()}: config changed since runs/{folder.name} ({what}); running it under the new config"


def outcome(trial: Trial, results: dict, *, skipped: bool) -> dict:
    """The summary.json entry of a trial from its results (keys in a fixed order)."""
    return dict(task=trial.cfg.task, robot=trial.cfg.robot, config=trial.label, config_id=trial.config_id,
                sweep={k: _json_value(v) for k, v in trial.sweep}, seed=trial.seed,
                folder=f"runs/{trial.folder.name}", success=bool(results["success"]),
                failure_class=results.get("failure_class"), seconds=results.get("seconds", {}), skipped=skipped)


def _json_value(value):
    return list(value) if isinstance(value, tuple) else value


def error_outcome(trial: Trial, error: str, trace: str | None) -> dict:
    """The summary.json entry of a trial that crashed (no run folder; retried on the next rerun)."""
    entry = outcome(trial, {"success": False, "failure_class": "error", "seconds": {}}, skipped=False)
    entry.update(error=error, traceback=trace)
    return entry


def run_trial(trial: Trial, folder: Path, runner) -> dict:
    """Run ``trial`` with ``runner`` (``run_task``-compatible) into ``folder``; its outcome.

    An exception from the runner is an ``error`` outcome: a result of the evaluation, like a
    failure, and rerun on the next invocation since it leaves no folder. Ctrl-C propagates.
    """
    try:
        results, _ = runner(trial.cfg, out_dir=Path(folder), show_progress=False)
    except Exception as err:
        return error_outcome(trial, f"{type(err).__name__}: {err}", traceback.format_exc(limit=4))
    return outcome(trial, results, skipped=False)
