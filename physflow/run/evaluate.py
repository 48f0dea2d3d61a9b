"""``physflow eval``: seeded repeated runs of task configs, sweeps over their keys, and the tables.

Trial ``k`` of a config is ``run_task`` with ``seed = first_seed + k``, written to
``OUT/runs/<task>_<robot>_<config id>_seed<seed>/`` (``physflow.run.eval_trials``: the id is a
hash of the validated config, so a changed config or flow file gives new trials, and two configs
of one task x robot never share a folder). ``sweep`` (``--set KEY=V1,V2``,
``physflow.run.eval_sweep``) runs every value x config x seed.

Resuming: a trial whose folder holds a ``results.json`` of the same task, robot, seed and config
is read back instead of rerun; a folder whose results are unreadable or of another config is
rerun, and a line says so. Run folders are complete or absent, so an interrupted evaluation
resumes where it stopped. A trial that crashes is an ``error`` trial (with its message) and is
retried on the next invocation.

Serial by default, in this process. With ``parallel=RaySettings(...)``
(``physflow.run.eval_ray``; ``--workers N``, ``--ray-address ADDR``) the trials are Ray tasks
on a local instance started here or on a cluster, and their run folders come back to ``OUT``;
Ray is imported only then. Outputs in OUT are the same either way (``physflow.run.eval_tables``):
``summary.md``, ``summary.json`` (every trial's outcome) and ``failures.png``, each written
atomically.

From the command line::

    physflow eval tasks/configs/place_cup_panda.yaml --trials 10                 # serial
    physflow eval tasks/configs/*.yaml --trials 10 --workers 2                   # local Ray
    physflow eval cfg.yaml --set flow.candidates=1,3 --set rigid.follow_steps=80,120
    physflow eval cfg.yaml --trials 100 --ray-address auto --cpus-per-trial 2    # a cluster

A cluster is one started with ``ray start --head`` (and ``ray start --address HEAD:PORT`` on
the other nodes), each with this physflow installed; ``--ray-address auto`` finds one started
on this machine. Ray authenticates with the token in ``~/.ray/auth_token`` where its cluster
does; a driver naming an address then needs ``RAY_AUTH_MODE=token``, as any Ray driver does.
The exit code is 0, 1 when any trial crashed (``error``), 2 for a bad request (nothing run),
130 after Ctrl-C (the finished trials stay; rerun to resume).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from physflow.run.eval_folders import clean_dead_partials
from physflow.run.eval_progress import EvalProgress
from physflow.run.eval_tables import plot_failures, tables, write_summary
from physflow.run.eval_trials import (EvalInputError, plan_trials, read_finished, run_trial, sibling_note,
                                      trial_folder)

__all__ = ["EvalReport", "EvalInputError", "evaluate", "trial_folder", "tables", "plot_failures"]


@dataclass
class EvalReport:
    """trials: every trial's summary.json entry, in plan order; text: summary.md; notes: the
    lines said about reruns and dead workers."""

    trials: list
    text: str
    folder: Path
    notes: list

    @property
    def errors(self) -> int:
        """Trials that crashed (``failure_class == "error"``)."""
        return sum(t["failure_class"] == "error" for t in self.trials)


def evaluate(configs, *, trials: int, out_dir: Path, first_seed: int = 0, sweep=(), parallel=None,
             show_progress: bool = True, runner=None) -> EvalReport:
    """Run (or read back) ``trials`` seeds of every config (x every ``sweep`` value); write and
    return the tables.

    configs: ``TaskConfig`` list. sweep: ``((key, (v1, v2, ...)), ...)`` from
    ``physflow.run.eval_sweep.parse_sets``. parallel: ``physflow.run.eval_ray.RaySettings`` or
    None (serial, in this process). runner: ``run_task``-compatible callable (default
    ``physflow.run.runner.run_task``); on Ray its module must be importable by the workers.
    Raises ``EvalInputError`` / ``SweepError`` before writing anything for a bad request.
    """
    planned = plan_trials(configs, trials=trials, first_seed=first_seed, out_dir=out_dir, sweep=sweep)
    if runner is None:
        from physflow.run.runner import run_task as runner
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    runs = out_dir / "runs"
    progress = EvalProgress(len(planned), show_bar=show_progress)
    try:
        for name in clean_dead_partials(runs):
            progress.note(f"removed runs/{name}, left by a run that was killed")
        existing = sorted(p for p in runs.iterdir() if p.is_dir()) if runs.is_dir() else []
        ids = {t.config_id for t in planned}
        outcomes: list = [None] * len(planned)
        pending = []
        for i, trial in enumerate(planned):
            outcomes[i], why = read_finished(trial)
            if outcomes[i] is None:
                why = why or sibling_note(trial, existing, ids)
                if why:
                    progress.note(why)
                pending.append(i)
        progress.read_back([e for e in outcomes if e is not None])
        if pending and parallel is not None:
            from physflow.run.eval_ray import run_on_ray

            done = run_on_ray([planned[i] for i in pending], runner, parallel, progress)
            for k, i in enumerate(pending):
                outcomes[i] = done[k]
        else:
            for i in pending:
                progress.started()
                outcomes[i] = run_trial(planned[i], planned[i].folder, runner)
                progress.finished(outcomes[i], planned[i].describe())
    finally:
        progress.close()
    text = write_summary(out_dir, outcomes)
    return EvalReport(outcomes, text, out_dir, progress.notes)
